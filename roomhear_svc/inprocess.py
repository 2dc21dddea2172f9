"""An in-process rig: the world and the three drivers' backends, found by name in the registry."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from roomhear_svc import registry
from roomhear_svc.contracts.lifecycle import bring_up
from roomhear_svc.contracts.protocols import Arms, Audio, Base


@dataclass
class Rig:
    base: Base
    arms: Arms
    audio: Audio
    world: Any  # the simulated world, when there is one: its truth is for reports only


def sim_rig(world_options: dict[str, Any], audio_options: dict[str, Any] | None = None) -> Rig:
    """World plus sim backends for base, arms and audio, all acting on one world, active."""
    world = registry.create("world", "sim", world_options)
    rig = Rig(
        base=registry.create("base", "sim", {}, world),
        arms=registry.create("arms", "sim", {}, world),
        audio=registry.create("audio", "sim", audio_options or {}, world),
        world=world,
    )
    for backend in (rig.base, rig.arms, rig.audio):
        bring_up(backend)
    return rig
