"""The ODrive CAN arms backend, unchanged, against simulated ODrive axes tied to the simulated world.

``configure`` starts simulated axes on the rig's python-can bus (``virtual`` in
CI) inside this process, then opens the hardware backend's bus on it: every
frame is the one a rig sees. Each setpoint moves the world's arms; one the
world refuses (an arm would touch a wall) trips the axis' limit switch
(MAX_ENDSTOP_PRESSED) before it moves, as a real arm's switch would.
"""

from __future__ import annotations

import threading
from typing import Any

from drivers.arms.backends.odrive_can import ArmsCanOptions, ArmsODrive
from drivers.can import cansimple as cs
from drivers.can.odrive_sim import SimAxesOptions, SimulatedAxes
from roomhear_svc.contracts.messages import EXTENSION_MAX_M, EXTENSION_MIN_M


class ArmsCanSimOptions(ArmsCanOptions, SimAxesOptions):
    pass


class SimulatedArmsODrive(SimulatedAxes, ArmsODrive):
    def __init__(self, opts: ArmsCanSimOptions, world: Any = None) -> None:
        super().__init__(opts)
        self.world = world
        self._settled = dict.fromkeys(self.nodes, 0.0)
        self._sim_lock = threading.Lock()

    def world_setpoint(self, node: int, start: float, target: float) -> int:
        """The world's arms take each new target at once; one it refuses trips the axis' limit switch."""
        with self._sim_lock:
            trial = dict(self._settled)
            trial[node] = target
            st = self._state_from(trial)
            ext = [min(max(e, EXTENSION_MIN_M), EXTENSION_MAX_M) for e in st.extensions_m]
            if not self.world.set_arms(st.rotation_rad, ext):
                return cs.AXIS_ERROR_MAX_ENDSTOP_PRESSED
            self._settled = trial
            return 0


def create(options: dict[str, Any], world: Any) -> SimulatedArmsODrive:
    return SimulatedArmsODrive(ArmsCanSimOptions(**options), world)
