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
from drivers.can.odrive_sim import SimAxesOptions, SimulatedAxes


class BaseCanSimOptions(BaseCanOptions, SimAxesOptions):
    pass


class SimulatedBaseODrive(SimulatedAxes, BaseODrive):
    def __init__(self, opts: BaseCanSimOptions, world: Any = None) -> None:
        super().__init__(opts)
        self.world = world
        self._pending: dict[int, tuple[float, float]] = {}
        self._sim_lock = threading.Lock()

    def world_setpoint(self, node: int, start: float, target: float) -> None:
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
                out = self.world.move(dl, 0.0, 0.0) if abs(dl) > 0 else None
                if out is not None and out.contact:
                    assert self.sim is not None  # the axes run whenever a setpoint reaches them
                    got = out.travelled_m * math.copysign(1.0, dl)
                    self.sim.retarget(self.o.left_node, (l0 + got) * self.turns_per_m * self.o.left_sign)
                    self.sim.retarget(self.o.right_node, (r0 + got) * self.turns_per_m)
            elif abs(dl + dr) < tol:  # turn on the spot
                self.world.move(0.0, 0.0, (dr - dl) / self.o.track_m)


def create(options: dict[str, Any], world: Any) -> SimulatedBaseODrive:
    return SimulatedBaseODrive(BaseCanSimOptions(**options), world)
