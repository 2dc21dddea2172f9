"""The services against a hostile or unlucky network: no payload disables a service, and a driver
that cannot learn the robot's emergency-stop latch starts latched.

A JSON integer of 5000 digits (Python's int refuses more than 4300) and an array nested 100 000
deep (the recursion limit) used to escape the command guard and kill the verb's worker: every later
command on it then timed out while liveliness still said the service was fine. A driver that
started asked ``roomhear/<robot>/*/safety``, which an ACL answers with nothing, and took the silence
for "not latched".
"""

from __future__ import annotations

import json
import threading
import time

import pytest

from roomhear_svc import transport
from roomhear_svc.contracts.messages import Empty
from tests.services import free_port

pytestmark = pytest.mark.services

POISON = {
    "5000 digits": b'{"dx_m": ' + b"9" * 5000 + b"}",
    "nested 100 000 deep": b"[" * 100_000 + b"]" * 100_000,
    "objects nested 100 000 deep": b'{"a":' * 100_000 + b"1" + b"}" * 100_000,
    "a bare 5000-digit number": b"9" * 5000,
    "an unterminated string": b'{"a": "' + b"x" * 10_000,
    "one byte over the bound": b'{"a": "' + b"x" * transport.MAX_REQUEST_BYTES + b'"}',
}


@pytest.fixture
def net():
    ep = f"tcp/127.0.0.1:{free_port()}"
    with (
        transport.session(transport.config("router", listen=[ep])),
        transport.session(transport.config("client", [ep])) as server,
        transport.session(transport.config("client", [ep])) as client,
    ):
        yield server, client, ep


def reachable(client, key: str, payload: bytes = b"", within_s: float = 10.0) -> None:
    """Wait until ``key`` answers: a queryable declared a moment ago may not have reached the client
    through the router yet (on a busy machine, long enough for a first query to find nobody)."""
    deadline = time.monotonic() + within_s
    while True:
        try:
            transport.call(client, key, payload, 0.5)
            return
        except transport.NoReply:
            assert time.monotonic() < deadline, f"{key}: not served within {within_s:g} s"


def error_of(client, key: str, payload: bytes) -> transport.RemoteError:
    with pytest.raises(transport.RemoteError) as err:
        transport.call(client, key, payload, 5.0)
    return err.value


def test_poison_payloads_get_an_error_and_every_command_and_read_still_answers(net):
    server, client, ep = net
    moved: list[float] = []
    svc = transport.Service(server, "rh1", "base")
    svc.serve("move", lambda p: moved.append(json.loads(p)["dx_m"]) or b"{}", command=True)

    def pose(p: bytes) -> bytes:
        if p:
            Empty.model_validate_json(p)  # as every driver's read does
        return b'{"x": 0}'

    svc.serve("pose", pose)
    svc.alive()
    try:
        reachable(client, "roomhear/rh1/base/pose")
        for name, p in POISON.items():
            for verb in ("move", "pose"):
                e = error_of(client, f"roomhear/rh1/base/{verb}", p)
                assert e.code in ("invalid_request", "not_a_command"), (name, verb, e)
                assert "payload" in str(e), (name, verb, e)
        assert moved == []  # nothing acted on any of them
        assert transport.call(client, "roomhear/rh1/base/move", b'{"dx_m": 0.1}', 5.0) == b"{}"
        assert transport.call(client, "roomhear/rh1/base/pose", b"", 5.0) == b'{"x": 0}'
        assert moved == [0.1]
        assert svc.restarts == 0  # refused by the guard, not survived by luck
    finally:
        svc.close()


def test_the_bounds_refuse_only_what_no_request_of_the_protocol_is():
    ok = json.dumps({"room": {"corners": [[0, 0], [6.123456789012345, 0], [6, 5]]}, "note": "[[[[{{{{" * 100})
    assert transport.payload_problem(ok.encode()) is None  # brackets inside a string are not nesting
    assert transport.payload_problem(b'{"a": -1.2345678901234567e-300}') is None
    assert transport.payload_problem(json.dumps([[[1]]]).encode()) is None
    deep = b"[" * (transport.MAX_JSON_DEPTH + 1) + b"]" * (transport.MAX_JSON_DEPTH + 1)
    assert "nested" in (transport.payload_problem(deep) or "")
    assert "number" in (transport.payload_problem(b"[" + b"1" * 65 + b"]") or "")
    with pytest.raises(ValueError, match="not JSON"):
        transport.loads(b'{"a": "')


def test_a_worker_that_dies_anyway_is_replaced_and_its_liveliness_says_so(net):
    server, client, ep = net
    calls: list[bytes] = []

    def fragile(p: bytes) -> bytes:
        calls.append(p)
        if p == b'{"die": true}':
            raise SystemExit("a backend's bug")  # a BaseException: no handler guard catches it
        return b"{}"

    seen: list[str] = []
    client.liveliness().declare_subscriber("roomhear/rh1/alive/*", lambda smp: seen.append(f"{smp.kind}"), history=True)
    svc = transport.Service(server, "rh1", "arms")
    svc.serve("set", fragile, command=True)
    svc.alive()
    try:
        reachable(client, "roomhear/rh1/arms/set", b'{"x": 0}')  # else the fatal query could find nobody
        with pytest.raises(transport.NoReply):  # the query that killed it gets no answer ...
            transport.call(client, "roomhear/rh1/arms/set", b'{"die": true}', 1.5)
        assert transport.call(client, "roomhear/rh1/arms/set", b'{"x": 1}', 5.0) == b"{}"  # ... the next does
        assert svc.restarts == 1
        deadline = time.monotonic() + 5
        while len(seen) < 3 and time.monotonic() < deadline:
            threading.Event().wait(0.05)
        assert [k.split(".")[-1] for k in seen] == ["PUT", "DELETE", "PUT"]  # up, gone, back
    finally:
        svc.close()


def test_a_flood_is_answered_busy_beyond_the_queue_not_held_in_memory(net):
    server, client, ep = net
    release = threading.Event()
    svc = transport.Service(server, "rh1", "audio")
    svc.serve("measure", lambda p: release.wait(10) and b"{}", command=True)
    svc.serve("state", lambda p: b"{}")  # a read to know the service is reachable before the flood
    try:
        reachable(client, "roomhear/rh1/audio/state")
        replies = [
            client.get("roomhear/rh1/audio/measure", payload=b"{}", timeout=10.0)
            for _ in range(transport.MAX_QUEUED + 5)
        ]
        deadline = time.monotonic() + 10.0  # the queue full, however busy the machine (a fixed 0.5 s was not)
        while svc.waiting() < transport.MAX_QUEUED and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.5)  # and the queries behind them, sent before, refused
        release.set()
        codes = []
        for r in replies:
            for reply in r:
                codes.append(
                    "ok" if reply.ok is not None else json.loads(reply.err.payload.to_bytes())["error"]["code"]
                )
        assert codes.count("busy") >= 4  # one in the handler, MAX_QUEUED waiting, the rest refused
        assert codes.count("ok") == len(codes) - codes.count("busy")
    finally:
        svc.close()


def test_a_driver_that_cannot_learn_the_latch_starts_latched_unseen_until_the_planner_answers(net):
    from drivers.service import run
    from drivers.world.service import serve_world
    from roomhear_svc.contracts.messages import SafetyState
    from roomhear_svc.contracts.rig import parse_rig
    from sim.world import create as create_world

    server, client, ep = net
    world = create_world({"room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}, "start": [2, 2], "seed": 1})
    world_svc = serve_world(server, "rh1", world)
    world_svc.alive()
    rig = parse_rig(
        {"robot": "rh1", "base": {"backend": "sim"}, "arms": {"backend": "sim"}, "audio": {"backend": "sim"}}
    )
    stop = threading.Event()
    seen: list[str] = []
    client.liveliness().declare_subscriber("roomhear/rh1/alive/arms", lambda smp: seen.append(str(smp.kind)))
    driver = threading.Thread(target=run, args=("arms", rig, [ep], stop, {}), daemon=True)
    driver.start()
    cmd = b'{"rotation_rad": 0.3, "extensions_m": [0.2, 0.2, 0.2, 0.2]}'
    planner = None
    try:
        deadline = time.monotonic() + 20
        while True:  # serving its reads, latched for want of an answer
            try:
                st = SafetyState.model_validate_json(transport.call(client, "roomhear/rh1/arms/safety", b"", 1.0))
                break
            except transport.NoReply:
                assert time.monotonic() < deadline
        assert st.estopped and st.unknown
        assert error_of(client, "roomhear/rh1/arms/set", cmd).code == "estopped"  # nothing moves
        time.sleep(1.5)
        assert seen == []  # and the planner, which commands what it sees alive, does not see it
        planner = transport.Service(server, "rh1", "planner")
        planner.serve("safety", lambda p: SafetyState(estopped=False).model_dump_json().encode())
        deadline = time.monotonic() + 10
        while not seen:
            assert time.monotonic() < deadline, "the driver did not arm once the planner answered"
            time.sleep(0.05)
        assert json.loads(transport.call(client, "roomhear/rh1/arms/set", cmd, 5.0))["rotation_rad"] == 0.3
        assert not SafetyState.model_validate_json(
            transport.call(client, "roomhear/rh1/arms/safety", b"", 2.0)
        ).estopped
    finally:
        stop.set()
        driver.join(10)
        if planner is not None:
            planner.close()
        world_svc.close()


def test_a_render_beyond_the_budget_is_refused_at_once_naming_the_field(net):
    """2 s of a 6x5x3 room's RIRs used to allocate some 36 GiB and hold the world's lock for 14-25 s;
    the room in the loop's 0.5 s (sim.room_loop) must stay within the budget (CI's audio tests found
    a 1 GiB memory budget refusing it)."""
    import re
    import resource

    from drivers.audio.backends.sim import SimAudio, SimAudioOptions
    from drivers.service import handlers
    from drivers.world.service import serve_world
    from roomhear_svc.contracts.lifecycle import bring_up
    from sim.room_loop import LoopOptions
    from sim.world import create as create_world

    server, client, _ = net
    world = create_world({"room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]], "height": 3.0}, "start": [2, 2]})
    svc = serve_world(server, "rh1", world)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    try:
        t0 = time.monotonic()
        e = error_of(client, "roomhear/rh1/sim/render", b'{"duration_s": 2.0}')
        assert time.monotonic() - t0 < 2.0
        assert e.code == "invalid_request" and e.field == "duration_s", e
        longest = float(re.search(r"at most ([0-9.]+) s", e.message).group(1))
        assert LoopOptions().rir_length_s <= longest < 2.0, e.message
        assert world.renders == 0
        assert len(transport.call_full(client, "roomhear/rh1/sim/render", b'{"duration_s": 0.05}', 10.0).data) > 0
        audio = SimAudio(world, SimAudioOptions(fidelity="rir"))  # the driver's own verb names its own field
        bring_up(audio)
        ok, out = transport.handle(handlers("audio", audio, threading.Lock())["measure"], b'{"rir_length_s": 2.0}')
        err = json.loads(out)["error"]
        assert not ok and err["code"] == "invalid_request" and err["field"] == "rir_length_s"
    finally:
        svc.close()
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 512 * 1024  # KiB: nothing near it held


def test_an_unknown_planner_is_a_bad_request_naming_the_field_not_a_fault(net, tmp_path):
    from roomhear_svc.planner_service import PlannerService

    server, client, _ = net
    planner = PlannerService(server, "rh1", str(tmp_path / "map.sqlite"), resume=False)
    try:
        e = error_of(client, "roomhear/rh1/planner/start", b'{"planner": "nope"}')
        assert e.code == "invalid_request" and e.field == "planner" and "available: " in e.message
        assert planner._thread is None  # nothing started
    finally:
        planner.close()


def test_the_worlds_move_obeys_base_moves_limits_whoever_asks(net):
    """Any client could ``sim/move`` the robot 5 m through the room in one step."""
    from drivers.world.service import serve_world
    from sim.world import create as create_world

    server, client, _ = net
    world = create_world({"room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}, "start": [2, 2], "heading_deg": 0})
    svc = serve_world(server, "rh1", world)
    try:
        before = world.pose.tolist()
        for p, field in (
            (b'{"dx_m": 5.0, "dy_m": 0, "dtheta_rad": 0}', "dx_m"),
            (b'{"dx_m": 0.4, "dy_m": 0.4, "dtheta_rad": 0}', "dx_m"),  # each within, the step not
            (b'{"dx_m": 0, "dy_m": 0, "dtheta_rad": 7.0}', "dtheta_rad"),
        ):
            e = error_of(client, "roomhear/rh1/sim/move", p)
            assert e.code == "invalid_request" and e.field == field, (p, e)
        assert world.pose.tolist() == before
        out = json.loads(transport.call(client, "roomhear/rh1/sim/move", b'{"dx_m": 0.5, "dy_m": 0, "dtheta_rad": 0}'))
        assert out["travelled_m"] == pytest.approx(0.5)
    finally:
        svc.close()
