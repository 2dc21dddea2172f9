"""The entry-point groups a third party installs into, and what is installed in them.

Apart from ``registry`` (which loads and builds what they name) so that a model that only needs the
names, as ``MissionConfig`` validating ``planner``, imports nothing that imports it back.
"""

from __future__ import annotations

from importlib.metadata import entry_points

BACKENDS = "roomhear.backends"  # ``<kind>.<name>``: a backend's factory
PLANNERS = "roomhear.planners"  # a name: a planner class, built from the mission config


def planners() -> list[str]:
    return sorted(ep.name for ep in entry_points(group=PLANNERS))
