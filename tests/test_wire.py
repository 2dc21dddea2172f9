"""The planner's side of the wire: its models, their JSON Schemas and docs, and what they accept."""

from __future__ import annotations

from pathlib import Path

import pytest

from roomhear_svc.config import MissionConfig
from roomhear_svc.inprocess import sim_rig
from roomhear_svc.mission import run_mission


def test_the_planner_wire_docs_are_generated_from_its_models():
    """docs/schema/*.json and docs/protocol.md's tables are what contracts/planner.py says today."""
    from roomhear_svc.contracts import planner as wire

    docs = Path(__file__).resolve().parent.parent / "docs"
    for name, text in wire.schemas().items():
        assert (docs / "schema" / name).read_text() == text, f"docs/schema/{name} is stale: run --write docs"
    proto = (docs / "protocol.md").read_text()
    assert wire.with_tables(proto) == proto, "docs/protocol.md's tables are stale: run --write docs"


def test_a_mission_result_and_its_map_parse_as_the_wire_models_and_refuse_what_they_do_not_know():
    from pydantic import ValidationError

    from roomhear_svc.contracts.planner import MapSnapshot, MissionResult

    rig = sim_rig({"room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}, "seed": 1}, {"fidelity": "rir"})
    res = run_mission(
        rig.base, rig.arms, rig.audio, MissionConfig(planner="fast", max_stops=2), truth=rig.world.truth()
    )
    parsed = MissionResult.model_validate(res)
    assert parsed.model_dump(mode="json", by_alias=True) == res
    assert parsed.errors is not None and parsed.truth is not None  # the simulator's truth rides along
    with pytest.raises(ValidationError, match="surprise"):
        MissionResult.model_validate({**res, "surprise": 1})
    with pytest.raises(ValidationError, match="status"):
        MapSnapshot.model_validate({"status": "dancing", "stops": 0, "measurements": 0, "walls": [], "corners": [],
                                    "dimensions": [], "trajectory": []})  # fmt: skip
