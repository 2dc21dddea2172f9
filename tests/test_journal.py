"""The mission journal: observations kept as versioned JSON, read back exactly, or refused."""

from __future__ import annotations

import dataclasses
import json
import pickle

import numpy as np
import pytest

from roomhear_svc import journal
from roomhear_svc.config import MissionConfig, world_spec
from roomhear_svc.inprocess import sim_rig
from roomhear_svc.mapstore import MapStore, UnreadableJournal
from roomhear_svc.mission import MissionLog, run_mission
from roomhear_svc.registry import make_planner


def same(a: object, b: object) -> bool:
    """Equal to the bit, type for type (a replayed planner must come out as the one that stopped)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()  # type: ignore[union-attr]
    if dataclasses.is_dataclass(a):
        return all(same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))  # type: ignore[arg-type]
    if isinstance(a, float | np.floating) and np.isnan(a):
        return bool(np.isnan(b))  # type: ignore[arg-type]
    return a == b


@pytest.fixture(scope="module")
def observations() -> list[object]:
    """Two stops of a 3D mission: scans (with the floor and ceiling heard) and a move."""
    world = {"room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]], "height": 3.0}, "seed": 2, "engine": "fast"}
    rig = sim_rig(world, {"fidelity": "rir"})
    cfg = MissionConfig(seed=2, planner="fast", max_stops=2, **world_spec(world))
    log = MissionLog()
    run_mission(rig.base, rig.arms, rig.audio, cfg, log=log)
    kinds = {type(o).__name__ for o in log.observations}
    assert kinds == {"ScanResult", "MoveResult"}
    assert any(getattr(o, "analysis", None) is not None and o.analysis.vertical is not None for o in log.observations)
    return log.observations


def test_every_observation_comes_back_to_the_bit(observations):
    for o in observations:
        assert same(journal.loads(journal.dumps(o)), o)


def test_a_planner_fed_the_journal_decides_as_the_one_fed_the_observations(observations):
    cfg = MissionConfig(seed=2, planner="fast", max_stops=2)
    a, b = make_planner(cfg), make_planner(cfg)
    a.start(), b.start()
    for o in observations:
        assert a.observe(o) == b.observe(journal.loads(journal.dumps(o)))


def test_an_older_versions_pickled_row_is_refused_by_mission_and_never_unpickled(tmp_path, observations):
    store = MapStore(tmp_path / "map.sqlite")
    store.begin("m1", {}, {"status": "running"})
    store.save("m1", {"status": "running"}, state={"observations": 1}, observation=(0, observations[0]))
    with store._lock, store._transaction():  # what v0.2 wrote
        store._db.execute(
            "UPDATE observations SET data = ?, crc = NULL WHERE mission_id = 'm1'", (pickle.dumps(observations[0]),)
        )
    with pytest.raises(UnreadableJournal) as got:
        store.unfinished()
    assert got.value.mission_id == "m1" and "pickle" in got.value.why
    assert store.get("m1") is not None  # the map stays readable
    store.close()


@pytest.mark.parametrize(
    "doc",
    [
        {"schema": "roomhear.observation/0", "observation": None},
        {"schema": journal.SCHEMA, "observation": {"$type": "Popen", "args": ["true"]}},
        {"schema": journal.SCHEMA, "observation": {"$type": "MoveResult", "pose": [0], "__class__": 1}},
        {"schema": journal.SCHEMA, "observation": {"$nd": "|O", "shape": [1], "b64": ""}},
        {"schema": journal.SCHEMA, "observation": {"$np": "<U3", "v": "abc"}},
    ],
)
def test_a_row_of_another_schema_type_field_or_dtype_is_refused_saying_so(doc):
    with pytest.raises(journal.UnreadableObservation):
        journal.loads(json.dumps(doc).encode())
