"""Faults on real processes: a driver SIGKILLed, the planner SIGKILLed, an emergency stop, mid-mission.

The room has no noise (``snr_db`` None), so every measurement is a pure
function of the robot's geometry: a mission that pauses, repeats the cut
command and resumes must end with exactly the result of an undisturbed run
in one process. That is how these tests show that a cut measurement is
repeated, not half-used or skipped, and that a resumed planner is the planner
it was.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from roomhear_svc import transport
from roomhear_svc.client import run as run_remote
from roomhear_svc.config import MissionConfig
from roomhear_svc.inprocess import sim_rig
from roomhear_svc.mission import run_mission
from roomhear_svc.watch import DriverWatch, rearm_latest
from tests.services import free_port, services

pytestmark = pytest.mark.services

ROOM = {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}
WORLD = {"room": ROOM, "start": [2.2, 1.6], "heading_deg": 25.0, "seed": 5, "engine": "fast"}
AUDIO = {"fidelity": "rir", "snr_db": None}
CFG = MissionConfig(seed=5, planner="fast")
PAPER = MissionConfig(seed=5, planner="paper")  # confirms walls one by one: something to lose


def in_process(cfg: MissionConfig) -> dict:
    rig = sim_rig(WORLD, AUDIO)
    return run_mission(rig.base, rig.arms, rig.audio, cfg, truth=rig.world.truth())


@pytest.fixture(scope="module")
def undisturbed() -> dict:
    return in_process(CFG)


def child_pid(endpoint: str, *words: str) -> int:
    """The pid of the `roomhear up` child whose command line holds the endpoint and all ``words``."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        if endpoint in argv and all(w in argv for w in words):
            return int(d.name)
    raise LookupError(f"no process with {endpoint} {words}")


def first_answer_after_restart(
    ep: str, s, old: int, words: tuple[str, ...], key: str, timeout_s: float = 30.0
) -> bytes:
    """The first answer of ``key`` from the child of `roomhear up` (``words``) that replaced pid ``old``."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if child_pid(ep, *words) != old:
                return transport.call(s, key, b"", 1.0)
        except (LookupError, transport.NoReply):
            pass
        assert time.monotonic() < deadline, f"{' '.join(words)} did not come back"
        time.sleep(0.02)


class Progress:
    """The planner's progress publications, timestamped on arrival."""

    def __init__(self, s) -> None:
        self.events: list[tuple[float, dict]] = []
        self._sub = s.declare_subscriber(
            "roomhear/rh1/planner/progress",
            lambda smp: self.events.append((time.monotonic(), json.loads(smp.payload.to_bytes()))),
        )

    def wait(self, pred, timeout_s: float, after: float = 0.0) -> tuple[float, dict]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, e in list(self.events):
                if t > after and pred(e):
                    return t, e
            time.sleep(0.01)
        raise AssertionError(f"no such progress within {timeout_s} s; last: {self.events[-3:]}")


@contextmanager
def running_with_client(tmp_path: Path) -> Iterator[tuple[str, Any]]:
    """`roomhear up` on the sim rig, and a client session on it."""
    with (
        services(WORLD, AUDIO, db=str(tmp_path / "map.sqlite")) as ep,
        transport.session(transport.config("client", [ep])) as s,
    ):
        yield ep, s


def mission_in_thread(ep: str, cfg: MissionConfig = CFG) -> tuple[threading.Thread, list[dict]]:
    out: list[dict] = []
    t = threading.Thread(target=lambda: out.append(run_remote(ep, cfg)), daemon=True)
    t.start()
    return t, out


def same_result(got: dict, want: dict, tol: float = 1e-9) -> None:
    assert got["success"], got["reason"]
    assert got["stops"] == want["stops"] and got["measurements"] == want["measurements"]
    assert np.max(np.abs(np.array(got["corners"]) - np.array(want["corners"]))) < tol


def test_a_driver_killed_mid_mission_pauses_it_within_2s_and_it_ends_as_if_nothing_happened(tmp_path, undisturbed):
    with running_with_client(tmp_path) as (ep, s):
        prog = Progress(s)
        t, out = mission_in_thread(ep)
        prog.wait(lambda e: e["measurements"] >= 3, 60)
        old = child_pid(ep, "driver", "audio")
        killed = time.monotonic()
        os.kill(old, signal.SIGKILL)
        paused_at, paused = prog.wait(lambda e: e["status"] == "paused", 10)
        print(f"driver killed: the mission paused {paused_at - killed:.3f} s later")  # docs/reliability.md
        assert paused_at - killed < 2.0, f"noticed after {paused_at - killed:.2f} s"
        assert "audio" in paused["paused_reason"]
        prog.wait(lambda e: e["status"] == "running", 30, after=paused_at)  # resumed once the driver is back
        t.join(180)
        assert child_pid(ep, "driver", "audio") != old  # `up` started it again
    same_result(out[0], undisturbed)


def test_the_planner_killed_mid_mission_resumes_from_its_database_and_loses_nothing(tmp_path):
    undisturbed = in_process(PAPER)
    with running_with_client(tmp_path) as (ep, s):
        prog = Progress(s)
        t, out = mission_in_thread(ep, PAPER)
        prog.wait(lambda e: e["walls"] >= 1, 120)
        before = json.loads(transport.call(s, "roomhear/rh1/map", b"", 5.0))
        os.kill(child_pid(ep, "planner"), signal.SIGKILL)
        t.join(240)
        after = json.loads(transport.call(s, "roomhear/rh1/map", b"", 5.0))
    res = out[0]
    same_result(res, undisturbed, tol=1e-6)
    assert res["mission_id"] == before["mission_id"] == after["mission_id"]
    assert before["status"] == "running" and 1 <= len(before["walls"]) < 4
    final = [(w["normal"], w["offset_m"]) for w in after["walls"]]
    for w in before["walls"]:  # every wall confirmed before the kill is in the final map, unchanged
        assert (w["normal"], w["offset_m"]) in final


@pytest.mark.timing
def test_an_emergency_stop_halts_every_driver_pauses_the_mission_until_rearmed(tmp_path, undisturbed):
    with running_with_client(tmp_path) as (ep, s):
        prog = Progress(s)
        safety: dict[str, dict] = {}
        subs = [
            s.declare_subscriber(
                f"roomhear/rh1/{d}/safety",
                lambda smp, d=d: safety.__setitem__(d, json.loads(smp.payload.to_bytes())),
            )
            for d in ("base", "arms", "audio")
        ]
        t, out = mission_in_thread(ep)
        prog.wait(lambda e: e["measurements"] >= 3, 60)
        s.put("roomhear/rh1/estop", b"whatever the payload")
        _, paused = prog.wait(lambda e: e["status"] == "paused", 10)
        assert "emergency stop" in paused["paused_reason"]
        deadline = time.monotonic() + 5
        while len(safety) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert all(safety[d]["estopped"] for d in ("base", "arms", "audio"))
        print("estop: halted in", {d: f"{safety[d]['halt_s'] * 1000:.2f} ms" for d in safety})
        assert all(safety[d]["halt_s"] < 0.1 for d in ("base", "arms", "audio"))
        arms = json.loads(transport.call(s, "roomhear/rh1/arms/get", b"", 5.0))
        with pytest.raises(transport.RemoteError) as refused:
            transport.call(s, "roomhear/rh1/arms/set", b'{"rotation_rad": 1.0, "extensions_m": [0.2, 0.2, 0.2, 0.2]}')
        assert refused.value.code == "estopped"
        with pytest.raises(transport.RemoteError, match="estopped"):
            transport.call(s, "roomhear/rh1/base/move", b'{"dx_m": 0.1, "dy_m": 0.0}')
        n = json.loads(transport.call(s, "roomhear/rh1/map", b"", 5.0))["measurements"]
        time.sleep(1.0)  # the robot stays stopped: no motion, no sweep
        assert json.loads(transport.call(s, "roomhear/rh1/arms/get", b"", 5.0)) == arms
        assert json.loads(transport.call(s, "roomhear/rh1/map", b"", 5.0))["measurements"] == n
        rearm_latest(s, "roomhear/rh1/planner/safety", "roomhear/rh1/rearm", 30.0)
        t.join(180)
        assert not any(v["estopped"] for v in safety.values())
        for sub in subs:
            sub.undeclare()
    same_result(out[0], undisturbed)


def test_roomhear_estop_and_rearm_from_the_command_line(tmp_path, capsys):
    from roomhear_svc.cli import main

    cmd = b'{"rotation_rad": 0.3, "extensions_m": [0.2, 0.2, 0.2, 0.2]}'
    with running_with_client(tmp_path) as (ep, s):
        assert main(["estop", "--connect", ep]) == 0
        deadline = time.monotonic() + 5
        while True:  # the sample is on its way; the latch follows within milliseconds
            try:
                transport.call(s, "roomhear/rh1/arms/set", cmd)
            except transport.RemoteError as exc:
                assert exc.code == "estopped"
                break
            assert time.monotonic() < deadline, "the arms never latched the estop"
            time.sleep(0.05)
        assert main(["rearm", "--connect", ep]) == 0
        assert json.loads(transport.call(s, "roomhear/rh1/arms/set", cmd))["rotation_rad"] == 0.3
    out = capsys.readouterr().out
    assert "emergency stop sent to rh1" in out and "rh1 re-armed" in out


def test_a_planner_stopped_cleanly_mid_mission_marks_it_interrupted_and_resumes_it(tmp_path, undisturbed):
    with running_with_client(tmp_path) as (ep, s):
        prog = Progress(s)
        t, out = mission_in_thread(ep)
        prog.wait(lambda e: e["measurements"] >= 3, 60)
        old = child_pid(ep, "planner")
        os.kill(old, signal.SIGTERM)
        _, said = prog.wait(lambda e: e["status"] == "interrupted", 20)  # said so before it went
        # the restarted planner's first answer: the mission runs again, and says so
        got = json.loads(first_answer_after_restart(ep, s, old, ("planner",), "roomhear/rh1/planner/result"))
        assert got["mission_id"] == said["mission_id"] and got["status"] == "running", got["status"]
        t.join(180)
    same_result(out[0], undisturbed)


def test_a_driver_lost_just_before_its_query_goes_out_pauses_the_call_and_repeats_it():
    """The race CI caught: the token cancelled before ``get`` made zenoh raise, and the mission failed."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with (
        transport.session(transport.config("router", listen=[ep])) as drv,
        transport.session(transport.config("client", [ep])) as s,
    ):
        q = drv.declare_queryable("roomhear/rc/audio/measure", lambda query: query.reply(query.key_expr, b"ok"))
        tokens = {d: drv.liveliness().declare_token(f"roomhear/rc/alive/{d}") for d in ("audio",)}
        paused: list[str] = []
        watch = DriverWatch(s, "rc", drivers=("audio",), on_pause=paused.append, pause_timeout_s=10.0)
        try:
            deadline = time.monotonic() + 5
            while "audio" not in watch.alive() and time.monotonic() < deadline:
                time.sleep(0.01)
            attempts: list[bool] = []

            def measure(tok):
                if not attempts:  # the driver dies between registering the token and sending the query
                    tokens["audio"].undeclare()
                    end = time.monotonic() + 5
                    while not tok.is_cancelled and time.monotonic() < end:
                        time.sleep(0.005)
                    threading.Timer(
                        0.3, lambda: tokens.update(audio=drv.liveliness().declare_token("roomhear/rc/alive/audio"))
                    ).start()
                attempts.append(tok.is_cancelled)
                return transport.call_full(s, "roomhear/rc/audio/measure", b"", 2.0, tok).payload

            assert watch.call("audio", measure) == b"ok"
            assert attempts == [True, False]  # the cut query was sent cancelled, then repeated whole
            assert paused == ["driver audio lost"]
        finally:
            watch.close()
            q.undeclare()
            with contextlib.suppress(zenoh.ZError):  # already undeclared if the test failed early
                tokens["audio"].undeclare()


def test_the_live_view_shows_a_running_mission_and_its_estop_halts_every_driver(tmp_path, undisturbed):
    """issue 18's live test: a Foxglove client (foxglove.sdk.v1) decodes the room and the markers of a
    mission running through the services; its /roomhear/estop halts every driver and pauses the mission,
    which ends as if undisturbed once re-armed."""
    import struct

    from websockets.sync.client import connect

    from roomhear_svc.ros2 import convert
    from roomhear_svc.ros2.live import LiveView
    from tests.test_ros2 import _frames

    store = convert.typestore()
    with running_with_client(tmp_path) as (ep, s), LiveView(s, "rh1", port=0) as view:
        prog = Progress(s)
        with connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            hello = [json.loads(f) for f in _frames(ws, time.monotonic() + 1.0) if isinstance(f, str)]
            chans = {c["topic"]: c["id"] for h in hello if h["op"] == "advertise" for c in h["channels"]}
            subs = [{"id": 1, "channelId": chans["/roomhear/room"]}, {"id": 2, "channelId": chans["/roomhear/markers"]}]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            estop = {"id": 9, "topic": "/roomhear/estop", "encoding": "json", "schemaName": "std_msgs/msg/Empty"}
            ws.send(json.dumps({"op": "advertise", "channels": [estop]}))
            time.sleep(0.3)
            t, out = mission_in_thread(ep)
            prog.wait(lambda e: e["measurements"] >= 3, 60)
            ws.send(b"\x01" + struct.pack("<I", 9) + b"{}")
            _, paused = prog.wait(lambda e: e["status"] == "paused", 10)
            assert "emergency stop" in paused["paused_reason"]
            for d in ("base", "arms", "audio"):
                st = json.loads(transport.call(s, f"roomhear/rh1/{d}/safety", b"{}", 5.0))
                assert st["estopped"] and st["backend"] == "estopped", (d, st)
            seen = {}  # what the viewer got while the mission ran (it is paused, not over)
            for f in _frames(ws, time.monotonic() + 1.5):
                if isinstance(f, bytes) and f[0] == 1:
                    seen[struct.unpack_from("<I", f, 1)[0]] = f[13:]
            room = store.deserialize_cdr(seen[1], "geometry_msgs/msg/PolygonStamped")
            marks = store.deserialize_cdr(seen[2], "visualization_msgs/msg/MarkerArray")
            assert room.header.frame_id == "map" and marks.markers[0].action == 3
            assert any(m.ns == "stops" for m in marks.markers)
            rearm_latest(s, "roomhear/rh1/planner/safety", "roomhear/rh1/rearm", 30.0)
            t.join(180)
    same_result(out[0], undisturbed)


def test_a_foreign_clients_measurement_during_a_mission_is_refused_and_changes_nothing(tmp_path):
    """In the simulator every sweep draws the world's next noise: another client's sweep mid-mission
    used to change the mission's result (and on a rig it would sound in its recordings)."""
    noisy = {**AUDIO, "snr_db": 30.0}
    rig = sim_rig(WORLD, noisy)
    alone = run_mission(rig.base, rig.arms, rig.audio, CFG, truth=rig.world.truth())
    with (
        services(WORLD, noisy, db=str(tmp_path / "map.sqlite")) as ep,
        transport.session(transport.config("client", [ep])) as s,
    ):
        prog = Progress(s)
        t, out = mission_in_thread(ep)
        prog.wait(lambda e: e["measurements"] >= 3, 60)
        with pytest.raises(transport.RemoteError) as e:
            transport.call(s, "roomhear/rh1/audio/measure", b'{"rir_length_s": 0.05}', 10.0)
        assert e.value.code == "busy" and e.value.field == "lease"
        t.join(180)
    same_result(out[0], alone)
    assert out[0]["corners"] == alone["corners"]  # to the bit: the world's noise was not touched


def test_the_audio_lease_is_taken_by_a_naming_request_and_frees_when_unused():
    from drivers.service import LEASE_S, Lease

    now = [0.0]
    lease = Lease(clock=lambda: now[0])
    lease.take(None)  # nobody holds it: anyone measures
    lease.take("planner-a")
    now[0] = LEASE_S - 1
    with pytest.raises(transport.RemoteError, match="busy"):
        lease.take(None)
    lease.take("planner-b")  # a restarted planner takes over
    now[0] = 2 * LEASE_S
    lease.take(None)  # unused for LEASE_S: free
