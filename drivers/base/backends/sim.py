"""Simulated base: moves the world's robot and reports wheel odometry (with the world's error model)."""

from __future__ import annotations

from typing import Any

from roomhear_svc.contracts.lifecycle import LifecycleBackend
from roomhear_svc.contracts.messages import BaseMove, BaseMoveResult, Pose2D
from sim.world import World


class SimBase(LifecycleBackend):
    """The lifecycle's transitions have nothing to open or arm; commands still need ``active``."""

    def __init__(self, world: World) -> None:
        self.world = world

    def move(self, cmd: BaseMove) -> BaseMoveResult:
        self.require_active("move")
        out = self.world.move(cmd.dx_m, cmd.dy_m, cmd.dtheta_rad)
        return BaseMoveResult(odometry=Pose2D.of(out.odometry), travelled_m=out.travelled_m, contact=out.contact)

    def pose(self) -> Pose2D:
        return Pose2D.of(self.world.odometry_pose())

    def odometry_frame(self) -> str:
        """The world's: its odometry lives in the world, so it outlives this backend."""
        return self.world.frame_id

    def stop(self) -> None:
        """Moves are instantaneous in the simulation; nothing is in flight to stop."""


def create(options: dict[str, Any], world: World) -> SimBase:
    if options:
        raise ValueError(f"{sorted(options)[0]}: the sim base backend takes no options")
    return SimBase(world)
