"""Commands act only when meant; the emergency-stop latch holds; a new world never runs an old mission.

Each test first reproduces the defect it guards against (issue 16) through a
plain zenoh client, as a new user would: an exploratory ``get`` on
``roomhear/**`` used to start a mission and release the latch, and a second
``roomhear up`` in another room resumed the first room's mission.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from roomhear_svc import transport
from roomhear_svc.contracts.rig import load_rig, planner_db, state_dir
from roomhear_svc.watch import rearm_latest
from tests.services import ROOT, free_port, services
from tests.test_faults import AUDIO, WORLD, Progress, child_pid, first_answer_after_restart

pytestmark = pytest.mark.services

# Every command the sim rig serves: planner, three drivers, the world.
COMMANDS = (
    ["planner/start", "planner/cancel", "rearm"]
    + [f"{d}/{v}" for d in ("base", "arms") for v in ("move", "stop", "rearm")]
    + ["audio/measure", "audio/rearm", "sim/move", "sim/set_arms", "sim/render"]
)
WILDCARDS = ("roomhear/**", "roomhear/rh1/**", "roomhear/rh1/*/**")


def explore(s, key_expr: str, payload: bytes | None) -> tuple[list[bytes], list[dict]]:
    """A plain client's ``get``, every reply kept: (answers, errors)."""
    kw = {} if payload is None else {"payload": payload}
    oks, errs = [], []
    for r in s.get(key_expr, timeout=5.0, consolidation=zenoh.ConsolidationMode.NONE, **kw):
        if r.ok is not None:
            oks.append(r.ok.payload.to_bytes())
        else:
            errs.append(json.loads(r.err.payload.to_bytes())["error"])
    return oks, errs


def robot_state(s) -> tuple:
    """What a command could change: the true pose, the arms, the mission, the latch."""
    truth = json.loads(transport.call(s, "roomhear/rh1/sim/truth", b"{}", 5.0))
    arms = json.loads(transport.call(s, "roomhear/rh1/arms/get", b"{}", 5.0))
    the_map = json.loads(transport.call(s, "roomhear/rh1/map", b"", 5.0))
    latch = json.loads(transport.call(s, "roomhear/rh1/planner/safety", b"", 5.0))["estopped"]
    return truth["pose"], arms["rotation_rad"], arms["extensions_m"], the_map["mission_id"], latch


def check_exploration_changes_nothing(s, payload: bytes | None) -> None:
    before = robot_state(s)
    for k in WILDCARDS:
        oks, errs = explore(s, k, payload)
        refused = [e for e in errs if e["code"] == "not_a_command"]
        # Every command the wildcard reaches answered, and refused; the reads answered too.
        assert len(refused) == len(COMMANDS), (k, payload, errs)
        assert "exactly its key" in refused[0]["message"]
        assert oks, f"{k}: no read answered"
    assert robot_state(s) == before


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    db = tmp_path_factory.mktemp("cmd") / "map.sqlite"
    with services(WORLD, AUDIO, db=str(db)) as ep, transport.session(transport.config("client", [ep])) as s:
        yield ep, s


def test_an_exploratory_get_starts_nothing_moves_nothing_and_every_query_is_answered(rig):
    _, s = rig
    check_exploration_changes_nothing(s, None)  # the first thing anyone types
    check_exploration_changes_nothing(s, b"{}")  # a JSON object, but not on the command's own key

    @settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(p=st.one_of(st.binary(max_size=32), st.just(b'{"planner": "fast"}'), st.just(b"[]")))
    def fuzz(p: bytes) -> None:
        check_exploration_changes_nothing(s, p)

    fuzz()


def test_the_latch_holds_against_wildcards_publications_and_restarts_and_yields_to_an_exact_rearm(rig):
    ep, s = rig
    cmd = b'{"rotation_rad": 0.3, "extensions_m": [0.2, 0.2, 0.2, 0.2]}'
    s.put("roomhear/rh1/estop", b"")
    deadline = time.monotonic() + 5
    while not json.loads(transport.call(s, "roomhear/rh1/arms/safety", b"", 5.0))["estopped"]:
        assert time.monotonic() < deadline
        time.sleep(0.02)

    def latched() -> None:
        with pytest.raises(transport.RemoteError, match="estopped"):
            transport.call(s, "roomhear/rh1/arms/set", cmd, 5.0)

    check_exploration_changes_nothing(s, None)
    check_exploration_changes_nothing(s, b"{}")
    latched()
    for k in ("roomhear/rh1/rearm", "roomhear/rh1/arms/rearm", "roomhear/rh1/base/rearm"):
        s.put(k, b"{}")  # a publication is not a query: nobody re-arms on it
    time.sleep(0.3)
    latched()

    # A driver that dies latched comes back latched: it asks the others before serving anything.
    old = child_pid(ep, "driver", "arms")
    os.kill(old, signal.SIGKILL)
    first_answer_after_restart(ep, s, old, ("driver", "arms"), "roomhear/rh1/arms/safety")  # it has asked the others
    assert json.loads(transport.call(s, "roomhear/rh1/arms/safety", b"", 5.0))["estopped"]
    latched()

    # So does a planner: the latch is kept in its database.
    old = child_pid(ep, "planner")
    os.kill(old, signal.SIGKILL)
    state = json.loads(first_answer_after_restart(ep, s, old, ("planner",), "roomhear/rh1/planner/safety"))
    assert state["estopped"]
    latched()

    rearm_latest(s, "roomhear/rh1/planner/safety", "roomhear/rh1/rearm", 30.0)  # the one way out: the exact key
    assert json.loads(transport.call(s, "roomhear/rh1/arms/set", cmd, 5.0))["rotation_rad"] == 0.3
    assert not json.loads(transport.call(s, "roomhear/rh1/planner/safety", b"", 5.0))["estopped"]


def test_a_mission_started_by_a_plain_zenoh_client_on_the_exact_key_succeeds(rig):
    _, s = rig
    oks, errs = explore(s, "roomhear/rh1/planner/start", json.dumps({"planner": "fast", "seed": 5}).encode())
    assert not errs and len(oks) == 1
    mid = json.loads(oks[0])["mission_id"]
    deadline = time.monotonic() + 120
    while True:
        st_ = json.loads(transport.call(s, "roomhear/rh1/planner/result", json.dumps({"mission_id": mid}).encode()))
        if st_["status"] not in ("running", "paused"):
            break
        assert time.monotonic() < deadline
        time.sleep(0.2)
    assert st_["status"] == "success"
    truth = np.array(json.loads(transport.call(s, "roomhear/rh1/sim/truth", b"{}"))["corners_start_frame"])
    got = np.array(st_["result"]["corners"])
    assert got.shape == truth.shape
    assert max(np.min(np.linalg.norm(truth - c, axis=1)) for c in got) < 0.01


# --- one folder, two worlds -------------------------------------------------------------
ROOM_B = "5x4"


@contextmanager
def up_process(folder: Path, room: str, port: int):
    """``roomhear up`` as a user runs it: its own process, in ``folder``, its state in ``folder/state``."""
    env = {**os.environ, "XDG_STATE_HOME": str(folder / "state")}
    cmd = [sys.executable, "-m", "roomhear_svc.cli", "up", "--room", room, "--start", "2.2,1.6", "--heading", "25"]
    cmd += ["--seed", "5", "--fidelity", "rir", "--listen", f"tcp/127.0.0.1:{port}"]
    p = subprocess.Popen(cmd, cwd=folder, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ep = f"tcp/127.0.0.1:{port}"
    try:
        with transport.session(transport.config("client", [ep], wait=True)) as s:
            assert not transport.wait_alive(s, "rh1", ["sim", "base", "arms", "audio", "planner"], 60.0)
            yield s, p
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        p.out_text, p.err_text = p.communicate(timeout=60)  # type: ignore[attr-defined]


def start_and_interrupt(folder: Path, room: str) -> str:
    """Start a mission, let it measure, SIGTERM ``up`` mid-mission; the mission id."""
    port = free_port()
    with up_process(folder, room, port) as (s, p):
        prog = Progress(s)
        mid = json.loads(transport.call(s, "roomhear/rh1/planner/start", b'{"planner": "fast", "seed": 5}'))[
            "mission_id"
        ]
        prog.wait(lambda e: e["mission_id"] == mid and e["measurements"] >= 8, 60)
        p.send_signal(signal.SIGTERM)
        prog.wait(lambda e: e["status"] == "interrupted", 30)
    return mid


def wait_result(s, mid: str, timeout_s: float = 180) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        got = json.loads(transport.call(s, "roomhear/rh1/planner/result", json.dumps({"mission_id": mid}).encode()))
        if got["status"] not in ("running", "paused", "interrupted"):
            return got
        assert time.monotonic() < deadline, got["status"]
        time.sleep(0.2)


@pytest.mark.slow
def test_a_new_world_or_the_same_one_started_again_abandons_the_old_mission_saying_why(tmp_path):
    from roomhear_svc.client import run as run_remote
    from roomhear_svc.config import MissionConfig

    old = start_and_interrupt(tmp_path, "6x5")
    assert (tmp_path / "state" / "roomhear" / "rh1" / "map.sqlite").exists()  # the state folder, not cwd
    assert not list(tmp_path.glob("*.sqlite"))

    with up_process(tmp_path, ROOM_B, port := free_port()) as (s, p):
        res = run_remote(f"tcp/127.0.0.1:{port}", MissionConfig(planner="fast", seed=5))
        assert res["success"] and res["errors"]["max_corner_error_m"] < 0.01
        assert sorted(np.round(res["dimensions"], 2)) == [4.0, 4.0, 5.0, 5.0]  # room B, not A
        was = json.loads(transport.call(s, "roomhear/rh1/planner/result", json.dumps({"mission_id": old}).encode()))
        assert was["status"] == "abandoned"
        kept = json.loads(transport.call(s, "roomhear/rh1/map", json.dumps({"mission_id": old}).encode()))
        assert kept["status"] == "abandoned" and kept["measurements"] >= 8 and "odometry" in kept["error"]
    assert p.err_text.count(f"mission {old} abandoned") == 1  # one line, saying why

    # The same options again: the same room, but the robot is back at its start, not where the
    # mission left it. It used to resume as if it were there (a 1.12 m jump); it is abandoned, saying why.
    again = start_and_interrupt(tmp_path, "6x5")
    with up_process(tmp_path, "6x5", free_port()) as (s, p):
        got = wait_result(s, again)
        kept = json.loads(transport.call(s, "roomhear/rh1/map", json.dumps({"mission_id": again}).encode()))
    assert got["status"] == "abandoned" and "where the robot stands" in kept["error"]
    assert kept["measurements"] >= 8  # what it measured is kept
    assert p.err_text.count(f"mission {again} abandoned") == 1


def test_the_database_lives_in_the_robots_state_folder(tmp_path, monkeypatch):
    rig = load_rig(ROOT / "deploy/rigs/sim.toml")
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg"))
    assert planner_db(rig) == str(tmp_path / "xdg" / "roomhear" / "rh1" / "map.sqlite")
    assert (tmp_path / "xdg" / "roomhear" / "rh1").is_dir()
    monkeypatch.delenv("XDG_STATE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert state_dir("rh2") == tmp_path / "home" / ".local" / "state" / "roomhear" / "rh2"
    assert planner_db(rig, "/elsewhere/x.sqlite") == "/elsewhere/x.sqlite"
