"""The ODrive CAN base backend, unchanged, against simulated ODrive wheels tied to the simulated world.

``configure`` starts simulated axes on the rig's python-can bus (``virtual`` in
CI) inside this process, then opens the hardware backend's bus on it. A
straight segment is asked of the world first, and the wheels are retargeted
to what it allows (a wall stops them, as it stops a real base).
"""

from __future__ import annotations

import math
import threading
from typing import Any

from drivers.base.backends.odrive_can import BaseCanOptions, BaseODrive
from drivers.can.sim_axes import SimAxesOptions
from sim.odrive import SimulatedODrives


class BaseCanSimOptions(BaseCanOptions, SimAxesOptions):
    pass


class SimulatedBaseODrive(BaseODrive):
    def __init__(self, opts: BaseCanSimOptions, world: Any = None) -> None:
        super().__init__(opts)
        self.sim_options = opts
        self._world = world
        self._pending: dict[int, tuple[float, float]] = {}
        self._sim_lock = threading.Lock()
        self.sim: SimulatedODrives | None = None

    def on_configure(self) -> None:
        o = self.sim_options
        self.sim = SimulatedODrives(
            self.nodes,
            channel=o.channel,
            interface=o.interface,
            time_scale=o.sim_time_scale,
            heartbeat_period_s=o.sim_heartbeat_period_s,
            watchdog_timeout_s=o.sim_watchdog_timeout_s,
            on_setpoint=self._world_moves if self._world is not None else None,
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

    def _world_moves(self, node: int, start: float, target: float) -> None:
        """Both wheels' setpoints make one segment: ask the world, then stop the wheels where it allows."""
        with self._sim_lock:
            sign = self.o.left_sign if node == self.o.left_node else 1.0
            self._pending[node] = (start * sign / self.turns_per_m, target * sign / self.turns_per_m)
            if len(self._pending) < 2:
                return
            (l0, l1), (r0, r1) = self._pending[self.o.left_node], self._pending[self.o.right_node]
            self._pending = {}
            dl, dr = l1 - l0, r1 - r0
            tol = 1e-4 * (abs(dl) + abs(dr)) + 1e-6  # setpoints travel as float32
            if abs(dl) + abs(dr) < 1e-6:
                return
            if abs(dl - dr) < tol:  # straight
                dl = dr = (dl + dr) / 2
                out = self._world.move(dl, 0.0, 0.0) if abs(dl) > 0 else None
                if out is not None and out.contact:
                    assert self.sim is not None  # the axes run whenever a setpoint reaches them
                    got = out.travelled_m * math.copysign(1.0, dl)
                    self.sim.retarget(self.o.left_node, (l0 + got) * self.turns_per_m * self.o.left_sign)
                    self.sim.retarget(self.o.right_node, (r0 + got) * self.turns_per_m)
            elif abs(dl + dr) < tol:  # turn on the spot
                self._world.move(0.0, 0.0, (dr - dl) / self.o.track_m)


def create(options: dict[str, Any], world: Any) -> SimulatedBaseODrive:
    return SimulatedBaseODrive(BaseCanSimOptions(**options), world)
