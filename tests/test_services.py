import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from roomhear_svc import client, transport
from roomhear_svc.client import run as run_remote
from roomhear_svc.config import MissionConfig
from roomhear_svc.contracts.rig import load_rig
from roomhear_svc.inprocess import sim_rig
from roomhear_svc.mission import run_mission
from tests.services import ROOT, services

pytestmark = pytest.mark.services

ROOM = {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}
WORLD = {"room": ROOM, "start": [2.2, 1.6], "heading_deg": 25.0, "seed": 5, "engine": "fast"}
AUDIO = {"fidelity": "rir", "snr_db": None}


def plain_map(endpoint: str) -> dict:
    """A client that knows nothing of roomhear but the key expression and JSON."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as s:
        for reply in s.get("roomhear/rh1/map", timeout=5.0):
            return json.loads(reply.ok.payload.to_bytes())
    raise AssertionError("no map reply")


def test_services_give_the_in_process_result_and_a_plain_zenoh_client_reads_the_map_meanwhile(tmp_path, monkeypatch):
    """One services mission (planner `paper`: many stops to read the map through): its result is the
    in-process one to the bit, and a client knowing only the key and JSON reads the map as it grows."""
    cfg = MissionConfig(seed=5)
    rig = sim_rig(WORLD, AUDIO)
    local = run_mission(rig.base, rig.arms, rig.audio, cfg, truth=rig.world.truth())
    # With no poll for an hour, only the planner's announcement of the end brings the result back.
    monkeypatch.setattr(client, "RESULT_POLL_S", 3600.0)
    got: list[dict] = []
    seen_running = []
    with services(WORLD, AUDIO, db=str(tmp_path / "map.sqlite")) as ep:
        assert plain_map(ep)["status"] == "idle"
        t = threading.Thread(target=lambda: got.append(run_remote(ep, cfg)), daemon=True)
        t.start()
        deadline = time.monotonic() + 120.0
        while t.is_alive() and time.monotonic() < deadline:
            m = plain_map(ep)
            if m["status"] == "running":
                seen_running.append(m)
            time.sleep(0.3)
        t.join(1.0)
        after = plain_map(ep)
    assert got, "the client did not return when the mission ended"
    remote = got[0]
    assert remote["success"] and local["success"]
    assert remote["stops"] == local["stops"] and remote["measurements"] == local["measurements"]
    assert np.max(np.abs(np.array(remote["corners"]) - np.array(local["corners"]))) < 1e-9
    assert remote["trajectory"] == local["trajectory"]
    assert remote["truth"] == local["truth"]
    assert seen_running, "the map was never read while the mission ran"
    assert any(len(m["trajectory"]) > 1 for m in seen_running)
    assert after["status"] == "success" and len(after["walls"]) == 4
    assert after["mission_id"] == seen_running[0]["mission_id"] == remote["mission_id"]
    assert np.allclose(after["corners"], remote["corners"])
    for w in after["walls"]:
        assert len(w["confirmations"]) == 3 and abs(np.linalg.norm(w["normal"]) - 1) < 1e-9


def test_a_mission_on_the_can_rig_maps_the_room(tmp_path):
    """sim-can.toml: base and arms on odrive_can against simulated ODrive axes, audio on sim."""
    world = {"room": ROOM, "seed": 4, "engine": "fast"}
    with services(world, AUDIO, rig="deploy/rigs/sim-can.toml", db=str(tmp_path / "map.sqlite")) as ep:
        res = run_remote(ep, MissionConfig(seed=4))
    assert res["success"], res["reason"]
    err = res["errors"]
    assert err["shape_correct"] and max(err["side_error_m"]) < 0.01


def test_up_publishes_states_answers_map_and_stops_cleanly_on_sigterm(tmp_path):
    import os
    import signal
    import subprocess
    import sys

    from tests.services import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    cmd = [
        sys.executable,
        "-m",
        "roomhear_svc.cli",
        "up",
        "--room",
        "6x5",
        "--seed",
        "1",
        "--listen",
        ep,
        "--db",
        str(tmp_path / "m.sqlite"),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        while not any("listening on " + ep in x for x in lines):  # other lines (start-up reports) may come first
            line = proc.stdout.readline()
            assert line, "".join(lines)
            lines.append(line)
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([ep]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        got = {"base": 0, "arms": 0}
        with zenoh.open(conf) as s:
            subs = [
                s.declare_subscriber(f"roomhear/rh1/{k}/state", lambda smp, k=k: got.__setitem__(k, got[k] + 1))
                for k in got
            ]
            time.sleep(1.5)
            for sub in subs:
                sub.undeclare()
            alive = sorted(str(r.ok.key_expr).rsplit("/", 1)[-1] for r in s.liveliness().get("roomhear/rh1/alive/*"))
        assert got["base"] >= 8 and got["arms"] >= 8  # 10 Hz publications
        assert alive == ["arms", "audio", "base", "planner", "sim"]
        # sim.toml's services are peers: one more, introduced by the router, links to each directly
        z = load_rig(ROOT / "deploy/rigs/sim.toml").zenoh
        assert z.mode == "peer"
        with transport.session(transport.config(z.mode, [ep], z.listen)) as p:
            deadline = time.monotonic() + 10.0
            while len(p.info.peers_zid()) < 5 and time.monotonic() < deadline:
                time.sleep(0.1)
            assert len(p.info.peers_zid()) == 5 and len(p.info.routers_zid()) == 1
        out = subprocess.run(
            [sys.executable, "-m", "roomhear_svc.cli", "map", "--connect", ep],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 0 and json.loads(out.stdout)["status"] == "idle"
        children = [int(p) for p in os.popen(f"pgrep -P {proc.pid}").read().split()]
        assert len(children) == 5
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
        assert "stopped" in proc.stdout.read()
        for c in children:  # every child is gone
            stat = Path(f"/proc/{c}/stat")
            assert not stat.exists() or stat.read_text().split()[2] == "Z"
    finally:
        if proc.poll() is None:
            proc.kill()


def test_the_map_survives_a_restart_of_the_planner_service(tmp_path):
    from roomhear_svc import transport
    from roomhear_svc.contracts.planner import MapSnapshot, MissionResult
    from roomhear_svc.mapstore import MapStore
    from roomhear_svc.planner_service import PlannerService
    from tests.services import free_port

    db = tmp_path / "map.sqlite"
    store = MapStore(db)
    snap = {
        "schema": "roomhear.map/2",
        "mission_id": "m1",
        "status": "success",
        "stops": 3,
        "measurements": 9,
        "walls": [
            {"point": [1.0, 0.0], "normal": [1.0, 0.0], "offset_m": 1.0, "spread_m": 0.0, "support": 3,
             "confirmations": []}
        ],
        "corners": [[1.0, 1.0]],
        "dimensions": [2.0],
        "trajectory": [[0.0, 0.0, 0.0]],
    }  # fmt: skip
    snap = MapSnapshot.model_validate(snap).stored()  # as a planner stores it
    result = MissionResult(
        success=True, reason="closed", planner="fast", seed=1, stops=3, measurements=9, path_length_m=1.0,
        contacts=0, rig_time_s=60.0, compute_time_s=1.0, corners=[[1.0, 1.0]], dimensions=[2.0], area_m2=None,
        walls=[], trajectory=[], stop_poses=[], clusters=[], config={"seed": 1},
    ).model_dump(mode="json", by_alias=True)  # fmt: skip
    store.begin("m1", {"seed": 1}, {**snap, "status": "running"})
    store.save("m1", snap, result)
    store.close()
    ep = f"tcp/127.0.0.1:{free_port()}"
    with (
        transport.session(transport.config("router", listen=[ep])),
        transport.session(transport.config("client", [ep])) as s,
    ):
        svc = PlannerService(s, "rh1", str(db))  # a fresh process would do exactly this
        time.sleep(0.2)
        try:
            assert json.loads(transport.call(s, "roomhear/rh1/map")) == snap
            res = json.loads(transport.call(s, "roomhear/rh1/planner/result", b'{"mission_id": "m1"}'))
            assert res["status"] == "success" and res["result"]["success"] is True
        finally:
            svc.close()


def test_a_mission_recorded_beside_the_services_holds_its_topics_and_every_measurement(tmp_path):
    """`roomhear record`: nothing but what the services publish; every measurement's RIRs (the audio
    driver publishes them), the room's last polygon the result's corners; a replay is refused by name."""
    from roomhear_svc.ros2.bag import Recording
    from roomhear_svc.ros2.live import ServiceRecorder
    from tests.test_ros2 import mcap_messages

    folder = tmp_path / "bag"
    with (
        services(WORLD, AUDIO) as ep,
        transport.session(transport.config("client", [ep])) as s,
        ServiceRecorder(s, "rh1", folder) as rec,
    ):
        time.sleep(2.0)  # its subscriptions reach the drivers through the router (a loaded CI machine: slowly)
        res = run_remote(ep, MissionConfig(seed=5, planner="fast"))
        assert rec.tap.ended.wait(10.0)  # the last progress says it ended
        time.sleep(0.5)  # the map read that follows it
    got = mcap_messages(folder)
    assert {"/tf", "/odom", "/joint_states", "/roomhear/rirs", "/rosout", "/roomhear/room", "/map"} <= set(got)
    assert len(got["/roomhear/rirs"]) == res["measurements"]
    last = got["/roomhear/rirs"][-1][1]
    assert last.samples_per_microphone * 4 == len(last.samples) and last.sample_rate == 96000
    corners = np.array([[p.x, p.y] for p in got["/roomhear/room"][-1][1].polygon.points])
    assert corners == pytest.approx(np.array(res["corners"]), abs=1e-6)
    with pytest.raises(ValueError, match="recorded beside services"):
        Recording(folder)
