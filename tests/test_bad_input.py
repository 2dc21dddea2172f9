"""Every query handler refuses bad payloads with a structured error naming the field, and nothing moves.

Hypothesis drives each handler (the drivers' on the sim backends, the world's,
the planner's) with generated payloads: bytes that are not JSON, JSON of any
shape, and valid requests with one field replaced by a bad value (NaN,
infinities, huge numbers, text, null, nested values) or an unknown field
added. Only payloads that the handler's own request model rejects are kept;
for each the handler must answer ``invalid_request`` (naming the field when
the payload is an object), and the world must be exactly as before: pose,
arms, renders, sweeps; no mission started. Over Zenoh a command's payload that
is not a JSON object is refused before its handler, as ``not_a_command``.
"""

from __future__ import annotations

import json
import threading
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel, ValidationError

from drivers.audio.backends.sim import SimAudio, SimAudioOptions
from drivers.service import Safety, handlers
from drivers.world.service import SimArms, SimMove, SimRender, serve_world
from roomhear_svc import transport
from roomhear_svc.config import MissionConfig
from roomhear_svc.contracts.lifecycle import bring_up
from roomhear_svc.contracts.messages import ArmsSet, BaseMove, Empty, MeasureRequest, Rearm, ResultRequest
from roomhear_svc.planner_service import PlannerService
from roomhear_svc.registry import create
from sim.world import create as create_world
from tests.services import free_port

ROOM = {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}
BAD = st.sampled_from(
    [float("nan"), float("inf"), float("-inf"), 1e308, -1e308, 10**30, "abc", None, [], {}, [0.3] * 7, {"x": 1}]
)
JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
    max_leaves=8,
)
VALID: dict[type[BaseModel], dict[str, Any]] = {
    BaseMove: {"dx_m": 0.1, "dy_m": 0.0, "dtheta_rad": 0.0},
    ArmsSet: {"rotation_rad": 0.5, "extensions_m": [0.2, 0.2, 0.2, 0.2]},
    MeasureRequest: {"rir_length_s": 0.02},
    Empty: {},
    Rearm: {"latch": 0},
    MissionConfig: {"planner": "fast", "seed": 1},
    ResultRequest: {"mission_id": "ab12"},
    SimMove: {"dx_m": 0.1, "dy_m": 0.0, "dtheta_rad": 0.0},
    SimArms: {"rotation_rad": 0.5, "extensions_m": [0.2, 0.2, 0.2, 0.2]},
    SimRender: {"duration_s": 0.02},
}


def payloads(model: type[BaseModel]) -> st.SearchStrategy[bytes]:
    valid = VALID[model]
    keys = sorted(valid) or ["schema_version"]
    mutated = st.builds(lambda k, v: json.dumps({**valid, k: v}).encode(), st.sampled_from(keys), BAD)
    extra = st.builds(lambda k: json.dumps({**valid, k: 1}).encode(), st.text(min_size=1, max_size=8))
    return st.one_of(st.binary(max_size=64), JSON.map(lambda v: json.dumps(v).encode()), mutated, extra)


def accepted(model: type[BaseModel], p: bytes) -> bool:
    if model is Empty and p == b"":
        return True  # an empty query is an empty request
    try:
        model.model_validate_json(p)
    except (ValidationError, ValueError):
        return False
    return True


def is_object(p: bytes) -> bool:
    try:
        return isinstance(json.loads(p), dict)
    except (ValueError, UnicodeDecodeError):
        return False


def refused_properly(out: tuple[bool, Any], p: bytes) -> None:
    ok, body = out
    assert not ok, f"accepted {p!r}"
    err = json.loads(body)["error"]
    assert err["code"] == "invalid_request", err
    if is_object(p):
        assert err["field"], f"no field named for {p!r}: {err}"


@pytest.fixture(scope="module")
def rig():
    world = create_world({"room": ROOM, "start": [2.0, 2.0], "seed": 1, "engine": "fast"})
    backends = {k: create(k, "sim", {"fidelity": "sweep"} if k == "audio" else {}, world) for k in ("base", "arms")}
    backends["audio"] = SimAudio(world, SimAudioOptions(fidelity="rir"))
    bring_up(backends["audio"])
    lock = threading.Lock()
    verbs = {}
    for kind, b in backends.items():
        safety = Safety(kind, "fz", b)
        verbs.update({(kind, v): h for v, h in handlers(kind, b, lock, safety).items()})
        verbs[(kind, "rearm")] = safety.rearm(lock)
    return world, backends, verbs


def world_state(world, audio) -> tuple:
    return (world.pose.tolist(), world.rotation_rad, world.extensions_m.tolist(), world.renders, audio.seq)


DRIVER_VERBS = [
    ("base", "move", BaseMove),
    ("base", "pose", Empty),
    ("base", "stop", Empty),
    ("arms", "set", ArmsSet),
    ("arms", "get", Empty),
    ("arms", "stop", Empty),
    ("audio", "measure", MeasureRequest),
    ("arms", "rearm", Rearm),
]


@pytest.mark.parametrize(("kind", "verb", "model"), DRIVER_VERBS, ids=[f"{k}/{v}" for k, v, _ in DRIVER_VERBS])
def test_driver_handlers_refuse_bad_payloads_and_nothing_moves(rig, kind, verb, model):
    world, backends, verbs = rig

    @settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(p=payloads(model))
    def check(p: bytes) -> None:
        assume(not accepted(model, p))
        before = world_state(world, backends["audio"])
        refused_properly(transport.handle(verbs[(kind, verb)], p), p)
        assert world_state(world, backends["audio"]) == before

    check()


WORLD_VERBS = [("move", SimMove), ("set_arms", SimArms), ("render", SimRender)]


@pytest.fixture(scope="module")
def world_service():
    ep = f"tcp/127.0.0.1:{free_port()}"
    world = create_world({"room": ROOM, "start": [2.0, 2.0], "seed": 1, "engine": "fast"})
    with transport.session(transport.config("router", listen=[ep])) as s:
        svc = serve_world(s, "fz", world)
        yield world, s
        svc.close()


@pytest.mark.parametrize(("verb", "model"), WORLD_VERBS, ids=[v for v, _ in WORLD_VERBS])
def test_world_handlers_refuse_bad_payloads_over_zenoh(world_service, verb, model):
    world, s = world_service

    @settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(p=payloads(model))
    def check(p: bytes) -> None:
        assume(not accepted(model, p))
        before = (world.pose.tolist(), world.rotation_rad, world.extensions_m.tolist(), world.renders)
        with pytest.raises(transport.RemoteError) as e:
            transport.call(s, f"roomhear/fz/sim/{verb}", p, 5.0)
        assert e.value.code == ("invalid_request" if is_object(p) else "not_a_command")
        assert (world.pose.tolist(), world.rotation_rad, world.extensions_m.tolist(), world.renders) == before

    check()


@pytest.fixture(scope="module")
def planner(tmp_path_factory):
    ep = f"tcp/127.0.0.1:{free_port()}"
    with transport.session(transport.config("router", listen=[ep])) as s:
        svc = PlannerService(s, "fz", str(tmp_path_factory.mktemp("db") / "map.sqlite"))
        yield svc
        svc.close()


PLANNER_VERBS = [("start", MissionConfig), ("result", ResultRequest), ("rearm", Rearm)]


@pytest.mark.parametrize(("verb", "model"), PLANNER_VERBS, ids=[v for v, _ in PLANNER_VERBS])
def test_planner_handlers_refuse_bad_payloads_and_start_nothing(planner, verb, model):
    handler = {"start": planner._start, "result": planner._result, "rearm": planner._rearm}[verb]

    @settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(p=payloads(model))
    def check(p: bytes) -> None:
        assume(not accepted(model, p) and p != b"")  # start with nothing: a mission with the defaults
        refused_properly(transport.handle(handler, p), p)
        assert planner._thread is None and planner.store.latest() is None

    check()


def test_a_limit_error_names_the_field_and_the_allowed_range(rig):
    _, _, verbs = rig
    ok, body = transport.handle(
        verbs[("arms", "set")], json.dumps(VALID[ArmsSet] | {"extensions_m": [0.2, 0.2, 0.9, 0.2]}).encode()
    )
    err = json.loads(body)["error"]
    assert not ok and err["field"] == "extensions_m" and "[0.1, 0.5]" in err["message"]
    ok, body = transport.handle(verbs[("base", "move")], b'{"dx_m": 0.4, "dy_m": 0.4}')
    err = json.loads(body)["error"]
    assert not ok and err["field"] == "dx_m" and "0.5 m" in err["message"]
    assert np.isfinite(json.loads(transport.handle(verbs[("base", "pose")], b"")[1])["x_m"])
