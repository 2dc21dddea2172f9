"""A differential-drive base on two ODrive wheel axes over CAN.

A relative move is turn-drive-turn; wheel turns from the geometry
(``wheel_radius_m``, ``track_m``, ``wheel_gear_ratio``), odometry integrated
from the wheel encoders. A drive that ends short of its target (the wheels
stopped: a bumper, a wall) is reported as contact.

Lifecycle: ``configure`` opens the bus and waits for both wheels' heartbeats,
``activate`` arms them, ``deactivate`` sets them idle. Against simulated axes
(rig ``sim-can.toml``) this same class runs under ``odrive_can_sim``.
"""

from __future__ import annotations

import contextlib
import math
import uuid
from typing import Any

import numpy as np
from pydantic import Field, model_validator

from drivers.can import cansimple as cs
from drivers.can.odrive import CanBusOptions, ODriveAxes, check_speed
from roomhear_svc.contracts.messages import BaseMove, BaseMoveResult, Pose2D


class BaseCanOptions(CanBusOptions):
    channel: str = "roomhear-base"
    left_node: int = Field(5, ge=0, le=63)
    right_node: int = Field(6, ge=0, le=63)
    wheel_radius_m: float = Field(0.05, gt=0)
    track_m: float = Field(0.3, gt=0, description="distance between the wheels")
    wheel_gear_ratio: float = Field(1.0, gt=0, description="motor turns per wheel turn")
    left_sign: float = Field(-1.0, description="+1 or -1: mirrored motors on a differential base")
    traj_vel_turns_s: float = Field(1.5, gt=0)
    traj_accel_turns_s2: float = Field(8.0, gt=0)
    move_timeout_s: float = Field(60.0, gt=0)
    max_speed_m_s: float = Field(0.5, gt=0, le=1.0, description="the base's speed limit at the wheels")

    @model_validator(mode="after")
    def _within_speed_limit(self) -> BaseCanOptions:
        metres_per_turn = 2 * math.pi * self.wheel_radius_m / self.wheel_gear_ratio
        check_speed(
            "traj_vel_turns_s", self.traj_vel_turns_s, metres_per_turn, "max_speed_m_s", self.max_speed_m_s, "m/s"
        )
        return self


class BaseODrive(ODriveAxes):
    o: BaseCanOptions

    def __init__(self, opts: BaseCanOptions) -> None:
        super().__init__(opts, dict.fromkeys([opts.left_node, opts.right_node], opts.traj_vel_turns_s), "base")
        self.turns_per_m = opts.wheel_gear_ratio / (2 * math.pi * opts.wheel_radius_m)
        self.odometry = np.zeros(3)
        self.frame_id = f"odrive-{uuid.uuid4().hex}"  # integrated here: a new process, a new frame

    def _wheels(self) -> tuple[float, float]:
        """Wheel travel in metres (forward positive) from the encoders."""
        left = self.bus.estimates(self.o.left_node)[0] * self.o.left_sign / self.turns_per_m
        right = self.bus.estimates(self.o.right_node)[0] / self.turns_per_m
        return left, right

    def _segment(self, d_left_m: float, d_right_m: float) -> tuple[float, float]:
        """Move each wheel by the given distance; returns what they really travelled."""
        l0, r0 = self._wheels()
        targets = {
            self.o.left_node: (l0 + d_left_m) * self.turns_per_m * self.o.left_sign,
            self.o.right_node: (r0 + d_right_m) * self.turns_per_m,
        }
        try:
            self.bus.move_to(targets, self.o.move_timeout_s)
        except Exception:
            with contextlib.suppress(Exception):  # keep the odometry of the part that was driven
                self.stop()
                l1, r1 = self._wheels()
                self._integrate(l1 - l0, r1 - r0)
            raise
        l1, r1 = self._wheels()
        return l1 - l0, r1 - r0

    def _integrate(self, dl: float, dr: float) -> None:
        d = (dl + dr) / 2
        dth = (dr - dl) / self.o.track_m
        th = self.odometry[2] + dth / 2
        self.odometry += np.array([d * math.cos(th), d * math.sin(th), dth])

    def move(self, cmd: BaseMove) -> BaseMoveResult:
        return self.commanded("move", lambda: self._move(cmd))

    def _move(self, cmd: BaseMove) -> BaseMoveResult:
        dist = math.hypot(cmd.dx_m, cmd.dy_m)
        face = math.atan2(cmd.dy_m, cmd.dx_m) if dist > 0 else 0.0
        half = self.o.track_m / 2
        self._integrate(*self._segment(-face * half, face * half))
        dl, dr = self._segment(dist, dist)
        self._integrate(dl, dr)
        travelled = (dl + dr) / 2
        contact = travelled < dist - 1e-3
        if not contact:
            back = cmd.dtheta_rad - face
            self._integrate(*self._segment(-back * half, back * half))
        return BaseMoveResult(odometry=Pose2D.of(self.odometry), travelled_m=max(travelled, 0.0), contact=contact)

    def pose(self) -> Pose2D:
        return Pose2D.of(self.odometry)

    def odometry_frame(self) -> str:
        return self.frame_id

    def stop(self) -> None:
        """Hold where the wheels are now."""
        for n in self.nodes:
            self.bus.send(n, cs.SET_INPUT_POS, cs.set_input_pos(self.bus.estimates(n)[0]))


def create(options: dict[str, Any]) -> BaseODrive:
    return BaseODrive(BaseCanOptions(**options))
