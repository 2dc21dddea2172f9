"""Simulated arms: the turret and the four extensions act on the world at once."""

from __future__ import annotations

from typing import Any

from roomhear_svc.contracts.lifecycle import LifecycleBackend
from roomhear_svc.contracts.messages import ArmsSet, ArmsState
from sim.world import World


class SimArms(LifecycleBackend):
    """The lifecycle's transitions have nothing to open or arm; commands still need ``active``."""

    def __init__(self, world: World) -> None:
        self.world = world

    def set(self, cmd: ArmsSet) -> ArmsState:
        self.require_active("set")
        ok = self.world.set_arms(cmd.rotation_rad, cmd.extensions_m)  # type: ignore[arg-type]
        st = self._state(fresh=False)
        return st if ok else st.model_copy(update={"ok": False, "detail": "an arm would touch a wall; not moved"})

    def state(self) -> ArmsState:
        return self._state(fresh=True)

    def _state(self, fresh: bool) -> ArmsState:
        """``fresh=False``: the state the world just returned with a command, without asking again."""
        rot, ext = self.world.arms_state() if fresh else self.world.arms_state(fresh=False)
        return ArmsState(rotation_rad=rot, extensions_m=[float(e) for e in ext])

    def stop(self) -> None:
        """Moves are instantaneous in the simulation; nothing is in flight to stop."""


def create(options: dict[str, Any], world: World) -> SimArms:
    if options:
        raise ValueError(f"{sorted(options)[0]}: the sim arms backend takes no options")
    return SimArms(world)
