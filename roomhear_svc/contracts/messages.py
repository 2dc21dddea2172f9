"""pydantic messages between planner and drivers.

Units are in the field names (metres, radians, seconds, hertz). Ranges are
validators, so a bad command is refused with the field named before anything
moves. Every message carries ``schema_version``.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from roomhear_svc.geometry import rotate, unrotate
from roomhear_svc.measurement.sweep import SweepConfig

SCHEMA_VERSION = 1
N_MICS = 4
MAX_AVERAGES = 64  # sweeps one measure request may average (64 at 1 s a sweep: about a minute in place)
EXTENSION_MIN_M = 0.1
EXTENSION_MAX_M = 0.5
MAX_STEP_M = 0.5


class Message(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    schema_version: int = Field(SCHEMA_VERSION, ge=SCHEMA_VERSION, le=SCHEMA_VERSION)


class Pose2D(Message):
    """A planar pose: position in metres, heading in radians (counter-clockwise from x)."""

    x_m: float = Field(0.0, ge=-1e4, le=1e4)
    y_m: float = Field(0.0, ge=-1e4, le=1e4)
    heading_rad: float = Field(0.0, ge=-1e4, le=1e4)

    def as_array(self) -> np.ndarray:
        return np.array([self.x_m, self.y_m, self.heading_rad])

    @classmethod
    def of(cls, a: np.ndarray) -> Pose2D:
        return cls(x_m=float(a[0]), y_m=float(a[1]), heading_rad=float(a[2]))


class BaseMove(Message):
    """Relative move in the robot frame: turn to face (dx, dy), drive there, end at heading + dtheta."""

    dx_m: float = Field(ge=-MAX_STEP_M, le=MAX_STEP_M)
    dy_m: float = Field(ge=-MAX_STEP_M, le=MAX_STEP_M)
    dtheta_rad: float = Field(0.0, ge=-math.pi, le=math.pi)

    @model_validator(mode="after")
    def _step(self) -> BaseMove:
        if math.hypot(self.dx_m, self.dy_m) > MAX_STEP_M + 1e-9:
            raise ValueError(f"dx_m: the step length hypot(dx_m, dy_m) must be at most {MAX_STEP_M} m")
        return self


def remaining_move(start: Pose2D, cmd: BaseMove, now: Pose2D) -> BaseMove | None:
    """What is left of ``cmd`` (given at ``start``) once the base stands at ``now``; None: nothing.

    A relative move cut by a fault must not be sent again whole: its target is
    fixed in the odometry frame, and only the rest of the way is driven.
    """
    ox, oy = rotate(cmd.dx_m, cmd.dy_m, start.heading_rad)
    tx, ty = start.x_m + ox, start.y_m + oy
    dx, dy = unrotate(tx - now.x_m, ty - now.y_m, now.heading_rad)
    dth = math.remainder(start.heading_rad + cmd.dtheta_rad - now.heading_rad, 2 * math.pi)
    if math.hypot(dx, dy) < 1e-6 and abs(dth) < 1e-9:
        return None
    return BaseMove(dx_m=dx, dy_m=dy, dtheta_rad=dth)


class BaseMoveResult(Message):
    odometry: Pose2D
    travelled_m: float
    contact: bool = Field(description="the base stopped early because it touched a wall")


def finish_move(
    move: Callable[[BaseMove], BaseMoveResult], start: Pose2D, cmd: BaseMove, now: Pose2D
) -> BaseMoveResult:
    """Drive what is left of a cut move (``move`` drives one command); it may have ended already.

    ``travelled_m`` is counted from ``start``, the pose the whole move was given at.
    """
    rest = remaining_move(start, cmd, now)
    out = move(rest) if rest is not None else BaseMoveResult(odometry=now, travelled_m=0.0, contact=False)
    travelled = math.hypot(out.odometry.x_m - start.x_m, out.odometry.y_m - start.y_m)
    return out.model_copy(update={"travelled_m": travelled})


class ArmsSet(Message):
    """Turret rotation (radians) and the four microphone extensions from the source (metres)."""

    rotation_rad: float = Field(ge=-2 * math.pi, le=2 * math.pi)
    extensions_m: list[float] = Field(min_length=N_MICS, max_length=N_MICS)

    @field_validator("extensions_m")
    @classmethod
    def _ext(cls, v: list[float]) -> list[float]:
        for i, e in enumerate(v):
            if not (math.isfinite(e) and EXTENSION_MIN_M - 1e-9 <= e <= EXTENSION_MAX_M + 1e-9):
                raise ValueError(f"extensions_m[{i}] must be in [{EXTENSION_MIN_M}, {EXTENSION_MAX_M}] m, got {e}")
        return v


class ArmsState(Message):
    rotation_rad: float
    extensions_m: list[float]
    ok: bool = True
    detail: str = ""

    def mic_positions(self) -> list[list[float]]:
        """Microphones in the robot frame, source at the origin: arm k at rotation + k * 90 degrees."""
        return [
            [e * math.cos(self.rotation_rad + k * math.pi / 2), e * math.sin(self.rotation_rad + k * math.pi / 2)]
            for k, e in enumerate(self.extensions_m)
        ]


class MeasureRequest(Message):
    rir_length_s: float = Field(0.1, ge=0.005, le=2.0)
    sweep: SweepConfig | None = None
    averages: int = Field(
        1,
        ge=1,
        le=MAX_AVERAGES,
        description="sweeps played in place, one after another, and averaged: the noise falls as 1/sqrt(averages)",
    )
    mics_m: list[list[float]] | None = Field(
        None, description="microphone positions (robot frame) from the arms' state; a real audio device needs them"
    )
    lease: str | None = Field(
        None,
        pattern=r"^[A-Za-z0-9_-]{1,64}$",
        description="who measures (the planner's): while a lease is in use, a measurement without it is answered busy",
    )

    @field_validator("mics_m")
    @classmethod
    def _mics(cls, v: list[list[float]] | None) -> list[list[float]] | None:
        if v is not None and (len(v) != N_MICS or any(len(p) != 2 or not all(abs(x) <= 2.0 for x in p) for p in v)):
            raise ValueError(f"mics_m must be {N_MICS} [x, y] pairs within 2 m of the source")
        return v


class Measurement(BaseModel):
    """Four RIRs with what is needed to use them. Sample 0 is the emission (``t0_s`` after it)."""

    model_config = ConfigDict(arbitrary_types_allowed=True, frozen=True)
    schema_version: int = SCHEMA_VERSION
    fs_hz: float
    rirs: np.ndarray  # (4, samples)
    mics_m: np.ndarray  # (4, 2), robot frame, source at the origin
    t0_s: float = 0.0
    timestamp_s: float = 0.0
    seq: int = 0
    averages: int = 1  # sweeps averaged into these RIRs


class NDArray(BaseModel):
    """A numpy array on the wire: little-endian ``dtype`` (``<f8``), ``shape``, and the C-order bytes.

    The bytes are either ``data`` (base64) or, for big arrays, the raw bytes that travel
    beside the message's JSON (``data`` absent; ``transport.Answer``), which spares both
    ends a base64 pass.
    """

    model_config = ConfigDict(extra="forbid")
    dtype: str = Field(pattern=r"^<f8$")
    shape: list[int]
    data: str | None = None

    @classmethod
    def of(cls, a: np.ndarray, inline: bool = True) -> NDArray:
        a = np.ascontiguousarray(a, dtype="<f8")
        return cls(dtype="<f8", shape=list(a.shape), data=base64.b64encode(a.tobytes()).decode() if inline else None)

    def array(self, beside: bytes | None = None) -> np.ndarray:
        if self.data is not None:
            raw = base64.b64decode(self.data)
        elif beside is not None:
            raw = beside
        else:
            raise ValueError("data: absent, and the message carries no raw bytes")
        a = np.frombuffer(raw, dtype="<f8")
        if a.size != int(np.prod(self.shape)):
            raise ValueError(f"data: {a.size} values do not fill shape {self.shape}")
        return a.reshape(self.shape).copy()


def raw(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype="<f8").tobytes()


class MeasurementWire(Message):
    """``Measurement`` on the wire (what ``audio/measure`` answers): the RIRs travel as raw bytes beside it."""

    fs_hz: float
    rirs: NDArray
    mics_m: list[list[float]]
    t0_s: float = 0.0
    timestamp_s: float = 0.0
    seq: int = 0
    averages: int = Field(1, ge=1, le=MAX_AVERAGES)

    @classmethod
    def encode(cls, m: Measurement) -> tuple[bytes, bytes]:
        head = cls(
            fs_hz=m.fs_hz,
            rirs=NDArray.of(m.rirs, inline=False),
            mics_m=np.asarray(m.mics_m, dtype=float).tolist(),
            t0_s=m.t0_s,
            timestamp_s=m.timestamp_s,
            seq=m.seq,
            averages=m.averages,
        )
        return head.model_dump_json().encode(), raw(m.rirs)

    @classmethod
    def decode(cls, payload: bytes, data: bytes | None) -> Measurement:
        w = cls.model_validate_json(payload)
        return Measurement(
            fs_hz=w.fs_hz,
            rirs=w.rirs.array(data),
            mics_m=np.asarray(w.mics_m, dtype=float),
            t0_s=w.t0_s,
            timestamp_s=w.timestamp_s,
            seq=w.seq,
            averages=w.averages,
        )


class Empty(Message):
    """A request or reply that carries nothing but the schema version."""


class ResultRequest(Message):
    """``planner/result``: one mission's status and result (default: the latest)."""

    mission_id: str | None = Field(None, pattern=r"^[A-Za-z0-9_-]{1,64}$")


class Cancel(Message):
    """``planner/cancel``: end the mission named, its motors stopped and its map kept.

    A cancel names its mission, as a re-arm names its latch: one meant for a mission that has ended
    cannot end the next one."""

    mission_id: str = Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")


class OdometryFrame(Message):
    """``base/frame``: names the frame the odometry is in. A base whose odometry restarted (a CAN
    driver started again) is in a new frame, and a map made in the old one no longer fits it."""

    frame_id: str = Field(min_length=1, max_length=128)


class SafetyState(Message):
    """``<service>/safety``: whether this service holds the emergency-stop latch."""

    estopped: bool
    halt_s: float | None = None
    detail: str = ""
    backend: str | None = Field(None, description="a driver's backend lifecycle state (contracts.lifecycle)")
    latch: int = Field(
        0, ge=0, description="how many emergency stops this service has seen: the number a ``rearm`` names"
    )
    unknown: bool = Field(
        False, description="latched only because it could not learn the robot's latch at start (fail closed)"
    )


class Rearm(Message):
    """``rearm``: release the latch of the emergency stop numbered ``latch`` (a ``safety`` read's).

    A re-arm names what it releases so that one issued before a later stop cannot clear that one:
    a re-arm waiting for a long measurement to end would otherwise land after a second stop and
    release it. It is refused (``stale_rearm``) unless ``latch`` is the latest stop's number."""

    latch: int = Field(ge=0, le=2**53)


class Ack(Message):
    ok: bool = True
    detail: str = ""
