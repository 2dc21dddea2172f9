"""What the ``odrive_can_sim`` backends add to a rig section: the simulated ODrive axes' own settings."""

from __future__ import annotations

from pydantic import BaseModel, Field


class SimAxesOptions(BaseModel):
    sim_time_scale: float = Field(1.0, gt=0, description="the simulated axes' clocks over real time")
    sim_heartbeat_period_s: float = Field(0.1, gt=0)
    sim_watchdog_timeout_s: float | None = Field(
        None, gt=0, description="the firmware watchdog (axis.config.watchdog_timeout); None: off"
    )
