"""The map database under SIGKILL, and services that outlive their router."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import pytest

from roomhear_svc import transport
from roomhear_svc.contracts.rig import parse_rig
from roomhear_svc.mapstore import MapStore, UnreadableJournal, open_store
from tests.services import ROOT, free_port

pytestmark = pytest.mark.services

WRITER = """
import sys
from roomhear_svc.mapstore import MapStore, UnreadableJournal, open_store
store = MapStore(sys.argv[1])
store.begin("m1", {}, {"status": "running", "n": 0})
n = 0
while True:
    n += 1
    store.save("m1", {"status": "running", "n": n, "walls": list(range(n % 50))},
               state={"observations": n}, observation=(n - 1, {"obs": n, "pad": "x" * 20000}))
    print(n, flush=True)
"""


def test_a_kill_during_a_write_leaves_the_previous_state_readable(tmp_path):
    """Map, state and observation go in one transaction: after any kill they agree with each other."""
    db = tmp_path / "map.sqlite"
    for round_ in range(3):
        if db.exists():
            for f in tmp_path.glob("map.sqlite*"):
                f.unlink()
        p = subprocess.Popen([sys.executable, "-c", WRITER, str(db)], stdout=subprocess.PIPE, cwd=ROOT)
        assert p.stdout is not None
        for _ in range(20 + 37 * round_):  # kill it somewhere in its stream of writes
            p.stdout.readline()
        p.send_signal(signal.SIGKILL)
        p.wait()
        store = MapStore(db)
        snap = store.latest()
        mid, _, state, obs = store.unfinished()
        assert mid == "m1" and snap["n"] >= 20 + 37 * round_
        assert state["observations"] == snap["n"] == len(obs)
        assert [o["obs"] for o in obs] == list(range(1, snap["n"] + 1))
        store.close()


@pytest.mark.parametrize("mode", ["client", "peer"])  # peer: as the services of sim.toml
def test_a_driver_service_outlives_a_restart_of_its_router(tmp_path, mode):
    """Its session reconnects by itself; queries in the gap time out instead of hanging."""
    from drivers.service import run

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    listen = ["tcp/127.0.0.1:0"] if mode == "peer" else []
    rig = parse_rig(
        {
            "robot": "rc",
            "zenoh": {"mode": mode, "listen": listen},
            "base": {"backend": "sim"},
            "arms": {"backend": "sim"},
            "audio": {"backend": "sim"},
        }
    )
    world_opts = json.dumps({"room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}, "start": [2, 2], "seed": 1})
    stop = threading.Event()
    zenoh_args = ["--mode", mode, *(a for e in listen for a in ("--listen", e))]
    world = subprocess.Popen(
        [sys.executable, "-m", "roomhear_svc.cli", "world", "--robot", "rc", "--connect", ep, *zenoh_args]
        + ["--world", world_opts],
        cwd=ROOT,
    )
    driver = threading.Thread(target=run, args=("arms", rig, [ep], stop, {}), daemon=True)
    try:
        with transport.session(transport.config("router", listen=[ep])) as r:
            driver.start()
            deadline = time.monotonic() + 30
            while True:
                try:
                    first = json.loads(transport.call(r, "roomhear/rc/arms/get", b"", 1.0))
                    break
                except (transport.NoReply, transport.RemoteError):
                    assert time.monotonic() < deadline
        # the router is gone: a client of the new one meets nobody at first, then the driver again
        time.sleep(1.0)
        with transport.session(transport.config("router", listen=[ep])) as r:
            t0 = time.monotonic()
            while True:
                try:
                    again = json.loads(transport.call(r, "roomhear/rc/arms/get", b"", 1.0))
                    break
                except (transport.NoReply, transport.RemoteError):
                    assert time.monotonic() - t0 < 20, "the driver did not come back"
            assert again == first
    finally:
        stop.set()
        driver.join(10)
        world.send_signal(signal.SIGTERM)
        world.wait(10)
    assert not driver.is_alive()  # and it still stops cleanly when told to


def a_mission(path, n: int = 4) -> None:
    """An unfinished mission of ``n`` observations, as a planner that died left it."""
    store = MapStore(path)
    store.begin("m1", {"planner": "fast"}, {"status": "running", "n": 0})
    for i in range(n):
        store.save("m1", {"status": "running", "n": i + 1}, state={"observations": i + 1}, observation=(i, {"obs": i}))
    store.set_latched("rh1", False)
    store.close()


def test_a_whole_journal_is_resumed_and_a_damaged_one_is_refused_saying_where(tmp_path):
    db = tmp_path / "map.sqlite"
    a_mission(db)
    store = MapStore(db)
    assert [o["obs"] for o in store.unfinished()[3]] == [0, 1, 2, 3]
    with store._lock, store._transaction():
        store._db.execute("DELETE FROM observations WHERE seq = 1")  # a deleted row: once replayed silently
    with pytest.raises(UnreadableJournal, match="observation 1 is missing"):
        store.unfinished()
    with store._lock, store._transaction():
        store._db.execute("DELETE FROM observations WHERE seq >= 1")  # the tail gone: fewer than counted
    with pytest.raises(UnreadableJournal, match="4 observations were logged, 1 are there"):
        store.unfinished()
    store.close()

    a_mission(db2 := tmp_path / "flip.sqlite")
    raw = bytearray(db2.read_bytes())
    at = raw.index(b'"obs":2')
    raw[at + 6] ^= 0x01  # one bit of observation 2 flipped on disk: still JSON, another number
    db2.write_bytes(bytes(raw))
    with pytest.raises(UnreadableJournal, match="observation 2 fails its checksum"):
        MapStore(db2).unfinished()


@pytest.mark.parametrize("damage", ["header", "truncated", "row not JSON"])
def test_a_damaged_database_is_moved_aside_and_the_planner_starts_clean_and_latched(tmp_path, damage):
    from roomhear_svc.planner_service import PlannerService

    db = tmp_path / "map.sqlite"
    a_mission(db, n=40)
    raw = db.read_bytes()
    if damage == "header":
        db.write_bytes(b"\x00" * 100 + raw[100:])
    elif damage == "truncated":
        db.write_bytes(raw[: len(raw) // 2])
    else:
        store = MapStore(db)
        with store._lock, store._transaction():
            store._db.execute("UPDATE missions SET state = '{\"observations\": ' WHERE id = 'm1'")
        store.close()
    ep = f"tcp/127.0.0.1:{free_port()}"
    with transport.session(transport.config("router", listen=[ep])) as s:
        planner = PlannerService(s, "rh1", str(db))  # raised, and so crash-looped, before
        try:
            assert planner.watch.estopped  # the latch was in the damaged file: fail closed
            assert json.loads(transport.call(s, "roomhear/rh1/map", b"", 5.0))["status"] == "idle"
            assert planner.store.latest() is None
        finally:
            planner.close()
    aside = list(tmp_path.glob("map.sqlite.damaged-*"))
    assert [p.name for p in aside if not p.name.endswith(("-wal", "-shm"))], "the damaged file was not kept"
    reopened, why = open_store(db)
    assert why is None  # the new database is whole
    reopened.close()


def test_sweeps_a_restart_lost_count_as_repeated_and_their_rig_time_as_spent(tmp_path):
    """The ledger is written after every arm setting; the state only with an observation. A planner that
    dies between them loses those sweeps: played again after the restart, they were missing from the
    count and the rig time."""
    from roomhear_svc.mission import Counters, resumed_counters

    store = MapStore(tmp_path / "map.sqlite")
    store.begin("m1", {}, {"status": "running"})
    at_obs = {"measurements": 36, "path_length_m": 0.5, "rig_time_s": 60.0, "contacts": 0, "repeated_sweeps": 0}
    store.save("m1", {"status": "running"}, state={"observations": 1, "counters": at_obs}, observation=(0, {"o": 0}))
    store.set_ledger("m1", at_obs | {"measurements": 40, "rig_time_s": 67.0})  # 4 sweeps later, the planner died
    _, _, state, _ = store.unfinished()
    k = resumed_counters(state["counters"], store.ledger("m1"))
    assert k == Counters(measurements=36, path_length_m=0.5, rig_time_s=67.0, contacts=0, repeated_sweeps=4)
    assert resumed_counters(at_obs, None) == Counters(**at_obs)  # a database from before the ledger
    assert resumed_counters(at_obs, at_obs) == Counters(**at_obs)  # died right after an observation: nothing lost
    store.close()
