"""Mission configuration and the rig-time model, in one place.

The rig-time model turns a mission into the time a real rig would take:
each sweep plays and then waits for the reverberation to die away; the arms
turn and slide at finite speeds; the base turns, drives and settles. The
defaults describe a small research platform (documented in docs/mission.md).
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from roomhear_svc.contracts.messages import EXTENSION_MAX_M, EXTENSION_MIN_M, MAX_STEP_M


class RigTimeModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    sweep_s: float = Field(1.0, gt=0, description="sweep playback (the sweep's own duration)")
    decay_s: float = Field(0.8, ge=0, description="silence recorded after the sweep (about RT60)")
    arm_turn_rad_s: float = Field(math.radians(90), gt=0, description="turret speed")
    arm_slide_m_s: float = Field(0.05, gt=0, description="extension lead-screw speed")
    arm_settle_s: float = Field(0.2, ge=0, description="vibration settling after an arm move")
    base_speed_m_s: float = Field(0.2, gt=0)
    base_turn_rad_s: float = Field(math.radians(60), gt=0)
    base_settle_s: float = Field(0.5, ge=0)

    def measurement(self) -> float:
        return self.sweep_s + self.decay_s

    def arms(self, d_rotation_rad: float, d_extension_m: float) -> float:
        if d_rotation_rad == 0 and d_extension_m == 0:
            return 0.0
        return abs(d_rotation_rad) / self.arm_turn_rad_s + abs(d_extension_m) / self.arm_slide_m_s + self.arm_settle_s

    def base(self, distance_m: float, turn_rad: float) -> float:
        return distance_m / self.base_speed_m_s + abs(turn_rad) / self.base_turn_rad_s + self.base_settle_s


class MissionConfig(BaseModel):
    """What a mission does, whatever the backends. Lengths in metres, angles in degrees."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    planner: str = "paper"
    seed: int = 0
    max_stops: int = Field(200, ge=1, le=100_000)
    rotations: int = Field(36, ge=1, le=360, description="arm orientations per stop")
    rotation_step_deg: float = Field(10.0, gt=0, le=90)
    extensions_m: tuple[float, ...] = Field((0.5, 0.3, 0.15), min_length=1)
    step_m: float = Field(0.5, gt=0, le=MAX_STEP_M, description="base motion per step")
    rir_length_s: float = Field(0.1, ge=0.01, le=2.0)
    c_m_s: float = Field(343.0, ge=200, le=450, description="speed of sound assumed by the estimator")
    angle_tol_deg: float = Field(2.0, gt=0, le=20)
    offset_tol_m: float = Field(0.03, gt=0, le=1)
    robot_radius_m: float = Field(0.15, gt=0, le=2, description="base footprint")
    no_progress_stops: int = Field(80, ge=1, description="stops without a new wall before giving up")
    odometry_error_frac: float = Field(
        0.0, ge=0, le=0.5, description="the base's odometry spec: distance error, 1-sigma fraction (0: exact)"
    )
    heading_drift_deg_per_m: float = Field(
        0.0, ge=0, le=20, description="the base's odometry spec: heading drift, 1-sigma degrees per metre driven"
    )
    measure_c: bool | None = Field(
        None, description="estimate the speed of sound from the direct paths (default: only for planner fast)"
    )
    closure: Literal["evidence", "paper", "walls"] = Field(
        "evidence",
        description="when a closed polygon is a success: 'evidence', every corner shown reached by both its walls; "
        "'walls', that and every wall heard along its edge, no stretch over 1 m unheard (a wall's middle may hold "
        "an opening no stop heard through); 'paper', Theorem 1 alone, as the paper wrote it (planner paper only; "
        "unsafe in a room that is not convex: an L closes as its bounding rectangle). Every planner gets the stops "
        "its closure asks for (planning.verify)",
    )

    min_level_db: float = Field(
        36.0,
        ge=0,
        le=200,
        description="source level at 1 m over the noise RMS that one RIR must reach; below it sweeps are averaged",
    )
    max_repeats: int = Field(16, ge=1, le=256, description="sweeps averaged at most per arm configuration")
    max_peaks: int | None = Field(
        None,
        ge=4,
        le=200,
        description="echo peaks picked per RIR (default: 20 for paper as in the paper, 40 for fast; twice that in 3d)",
    )

    @property
    def peaks(self) -> int:
        """In 3D the floor, the ceiling and every wall seen through them arrive among the walls' echoes:
        twice the peaks keep the far walls' and the corners' echoes among those picked."""
        if self.max_peaks is not None:
            return self.max_peaks
        return (40 if self.planner == "fast" else 20) * (2 if self.space == "3d" else 1)

    @property
    def measures_c(self) -> bool:
        return self.planner == "fast" if self.measure_c is None else self.measure_c

    space: Literal["plane", "3d"] = Field(
        "plane", description="'3d': a room with a floor and a ceiling (every real one); 'plane': the paper's flat world"
    )
    mic_height_m: float = Field(
        0.5, ge=0.05, le=20, description="the rig's height of the microphone plane above the floor (3d)"
    )

    @property
    def stop_params(self) -> dict[str, Any]:
        """What a stop's analysis needs to know of the world: ``StopParams`` fields."""
        return {"space": self.space, "mic_height_m": self.mic_height_m}

    rig_time: RigTimeModel = RigTimeModel()

    @model_validator(mode="after")
    def _closure(self) -> MissionConfig:
        if self.closure == "paper" and self.planner != "paper":
            raise ValueError(
                f"closure: 'paper' is planner paper's rule as the paper wrote it; planner {self.planner} "
                "has 'evidence' or 'walls'"
            )
        return self

    @field_validator("planner")
    @classmethod
    def _planner(cls, v: str) -> str:
        """An installed planner (entry point group ``roomhear.planners``): refused here, with the field,
        not when the mission starts (a start naming an unknown planner was answered as a fault)."""
        from roomhear_svc.plugins import planners

        known = planners()
        if v not in known:
            raise ValueError(f"planner: unknown planner {v!r} (available: {', '.join(known)})")
        return v

    @field_validator("extensions_m")
    @classmethod
    def _ext(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        for i, e in enumerate(v):
            if not EXTENSION_MIN_M <= e <= EXTENSION_MAX_M:
                raise ValueError(f"extensions_m[{i}] must be in [{EXTENSION_MIN_M}, {EXTENSION_MAX_M}] m, got {e}")
        return v


def world_spec(world: dict[str, Any]) -> dict[str, Any]:
    """MissionConfig's view of a simulated world: its odometry spec, and a 3D room's nominal array height."""
    out: dict[str, Any] = odometry_spec(world)
    room = world.get("room")
    if isinstance(room, dict) and room.get("height") is not None:
        out |= {"space": "3d", "mic_height_m": float(world.get("mic_height_m", 0.5))}
    return out


def odometry_spec(world: dict[str, Any]) -> dict[str, float]:
    """MissionConfig's odometry spec for a simulated base: the spec the world draws its errors from."""
    return {
        "odometry_error_frac": float(world.get("odometry_error_frac", 0.0)),
        "heading_drift_deg_per_m": math.degrees(float(world.get("odometry_heading_error_rad_per_m", 0.0))),
    }
