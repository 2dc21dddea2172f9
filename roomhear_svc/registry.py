"""Backends and planners by name, through entry-point groups.

As python-can finds its interfaces: in ``roomhear.backends``, ``<kind>.<name>``
(``audio.sim``, ``arms.odrive_can``, ``world.sim``) maps to a factory: a
hardware backend's is ``f(options)``, a simulated one's ``f(options, world)``
(only a sim backend is given the world: nothing on a rig can reach into the
simulation). A backend is built unconfigured (``contracts.lifecycle``). In
``roomhear.planners``, a name to a class built from the mission config.
roomhear_svc never imports a backend or planner module here, so a third party
can ship one (and the planners' shared base need not know its implementations).
"""

from __future__ import annotations

import inspect
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from roomhear_svc.config import MissionConfig
    from roomhear_svc.planning.base import Planner

from roomhear_svc.plugins import BACKENDS as GROUP
from roomhear_svc.plugins import PLANNERS, planners


class BackendNotFound(LookupError):
    pass


def available(kind: str) -> list[str]:
    return sorted(ep.name.split(".", 1)[1] for ep in entry_points(group=GROUP) if ep.name.startswith(kind + "."))


def load(kind: str, name: str) -> Any:
    for ep in entry_points(group=GROUP, name=f"{kind}.{name}"):
        return ep.load()
    raise BackendNotFound(
        f"backend: no {kind} backend named {name!r} (installed: {', '.join(available(kind)) or 'none'})"
    )


def wants_world(factory: Any) -> bool:
    return "world" in inspect.signature(factory).parameters


def create(kind: str, name: str, options: dict[str, Any] | None = None, world: Any = None) -> Any:
    """The backend, built and not yet configured; ``world`` goes to simulated backends only."""
    factory = load(kind, name)
    if wants_world(factory):
        if world is None:
            raise ValueError(f"backend: {kind} backend {name!r} simulates hardware and needs a world")
        return factory(dict(options or {}), world)
    return factory(dict(options or {}))


def make_planner(cfg: MissionConfig) -> Planner:
    """The planner ``cfg.planner`` names, built from ``cfg`` (a ``MissionConfig``)."""
    for ep in entry_points(group=PLANNERS, name=cfg.planner):
        planner: Planner = ep.load()(cfg)
        return planner
    raise ValueError(f"planner: unknown planner {cfg.planner!r} (available: {', '.join(planners())})")
