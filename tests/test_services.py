import json
import threading
import time

import numpy as np
import zenoh

from roomhear_svc.cli import _remote_mission
from roomhear_svc.config import MissionConfig
from roomhear_svc.inprocess import sim_rig
from roomhear_svc.mission import run_mission
from tests.services import services

ROOM = {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}
WORLD = {"room": ROOM, "start": [2.2, 1.6], "heading_deg": 25.0, "seed": 5, "engine": "fast"}
AUDIO = {"fidelity": "rir", "snr_db": None}


def test_services_give_the_in_process_result(tmp_path):
    cfg = MissionConfig(seed=5)
    rig = sim_rig(WORLD, AUDIO)
    local = run_mission(rig.base, rig.arms, rig.audio, cfg, truth=rig.world.truth())
    with services(WORLD, AUDIO, db=str(tmp_path / "map.sqlite")) as ep:
        remote = _remote_mission(ep, "rh1", cfg)
    assert remote["success"] and local["success"]
    assert remote["stops"] == local["stops"] and remote["measurements"] == local["measurements"]
    assert np.max(np.abs(np.array(remote["corners"]) - np.array(local["corners"]))) < 1e-9
    assert remote["trajectory"] == local["trajectory"]
    assert remote["truth"] == local["truth"]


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


def test_a_plain_zenoh_client_reads_the_map_during_and_after_a_mission(tmp_path):
    with services(WORLD, AUDIO, db=str(tmp_path / "map.sqlite")) as ep:
        assert plain_map(ep)["status"] == "idle"
        done: list[dict] = []
        t = threading.Thread(target=lambda: done.append(_remote_mission(ep, "rh1", MissionConfig(seed=5))))
        t.start()
        seen_running = []
        while t.is_alive():
            m = plain_map(ep)
            if m["status"] == "running":
                seen_running.append(m)
            time.sleep(0.3)
        t.join()
        after = plain_map(ep)
    assert seen_running, "the map was never read while the mission ran"
    assert any(len(m["trajectory"]) > 1 for m in seen_running)
    assert after["status"] == "success" and len(after["walls"]) == 4
    assert after["mission_id"] == seen_running[0]["mission_id"] == done[0]["mission_id"]
    assert np.allclose(after["corners"], done[0]["corners"])
    for w in after["walls"]:
        assert len(w["confirmations"]) == 3 and abs(np.linalg.norm(w["normal"]) - 1) < 1e-9


def test_a_mission_on_the_can_rig_maps_the_room(tmp_path):
    """sim-can.toml: base and arms on odrive_can against simulated ODrive axes, audio on sim."""
    world = {"room": ROOM, "seed": 4, "engine": "fast"}
    with services(world, AUDIO, rig="deploy/rigs/sim-can.toml", db=str(tmp_path / "map.sqlite")) as ep:
        res = _remote_mission(ep, "rh1", MissionConfig(seed=4))
    assert res["success"], res["reason"]
    err = res["errors"]
    assert err["shape_correct"] and max(err["side_error_m"]) < 0.01
