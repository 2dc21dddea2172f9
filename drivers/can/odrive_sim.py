"""What the ``odrive_can_sim`` backends share: the simulated axes' settings, and the axes themselves,
started on the rig's bus before the unchanged hardware backend opens it."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

from drivers.can.odrive import ODriveAxes
from sim.odrive import SimulatedODrives


class SimAxesOptions(BaseModel):
    sim_time_scale: float = Field(1.0, gt=0, description="the simulated axes' clocks over real time")
    sim_heartbeat_period_s: float = Field(0.1, gt=0)
    sim_watchdog_timeout_s: float | None = Field(
        None, gt=0, description="the firmware watchdog (axis.config.watchdog_timeout); None: off"
    )


class SimulatedAxes(ODriveAxes):
    """Put first in a sim backend's bases, before its hardware backend: ``configure`` starts simulated
    axes for every node on the bus (each setpoint handed to ``world_setpoint`` when there is a world),
    then opens the bus as the hardware backend does; ``close`` stops them after it."""

    sim: SimulatedODrives | None = None
    world: Any = None

    def world_setpoint(self, node: int, start: float, target: float) -> int | None:
        raise NotImplementedError

    def on_configure(self) -> None:
        o: Any = self.o  # the backend's options, with SimAxesOptions' fields
        self.sim = SimulatedODrives(
            self.nodes,
            channel=o.channel,
            interface=o.interface,
            time_scale=o.sim_time_scale,
            heartbeat_period_s=o.sim_heartbeat_period_s,
            watchdog_timeout_s=o.sim_watchdog_timeout_s,
            on_setpoint=self.world_setpoint if self.world is not None else None,
        )
        try:
            super().on_configure()
        except BaseException:
            self.sim.close()
            self.sim = None
            raise

    def on_close(self) -> None:
        super().on_close()
        if self.sim is not None:
            self.sim.close()
            self.sim = None
