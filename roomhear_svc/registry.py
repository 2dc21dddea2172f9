"""Backends by name, through the ``roomhear.backends`` entry-point group.

As python-can finds its interfaces: ``<kind>.<name>`` (``audio.sim``,
``arms.odrive_can``, ``world.sim``) maps to a factory ``f(options, world)``.
roomhear_svc never imports a backend module, so a third party can ship one.
"""

from __future__ import annotations

from importlib.metadata import entry_points
from typing import Any

GROUP = "roomhear.backends"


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


def create(kind: str, name: str, options: dict[str, Any] | None = None, world: Any = None) -> Any:
    return load(kind, name)(dict(options or {}), world)
