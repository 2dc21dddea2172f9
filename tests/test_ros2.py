"""Missions recorded as ROS 2 bags (rosbag2, MCAP), read by two independent readers, and replayed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from roomhear_svc.cli import main
from roomhear_svc.config import MissionConfig, world_spec
from roomhear_svc.inprocess import sim_rig
from roomhear_svc.mission import run_mission
from roomhear_svc.ros2 import convert
from roomhear_svc.ros2.bag import BagRecorder, Recording

pytestmark = pytest.mark.slow
WORLD = {"room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]], "height": 3.0}, "seed": 1, "engine": "fast"}


class Keep:
    """The audio as the planner got it: what the recording must hold."""

    def __init__(self, inner):
        self.inner, self.got = inner, []

    def measure(self, req, started=None):
        m = self.inner.measure(req, started)
        self.got.append(m.rirs)
        return m


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bags") / "mission"
    rig = sim_rig(WORLD, {"fidelity": "rir", "snr_db": 40.0})
    cfg = MissionConfig(seed=1, planner="fast", **world_spec(WORLD))
    audio = Keep(rig.audio)
    with BagRecorder(folder, cfg) as rec:
        base, arms, aud = rec.wrap(rig.base, rig.arms, audio)
        res = run_mission(base, arms, aud, cfg, progress=rec.progress, observer=rec.observer)
    assert res["success"], res["reason"]
    return folder, res, audio.got


def mcap_messages(folder: Path) -> dict[str, list[tuple[str, object]]]:
    """Every message, decoded by mcap + mcap-ros2-support (not by rosbags, which wrote them)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (bag,) = folder.glob("*.mcap")
    out: dict[str, list[tuple[str, object]]] = {}
    with bag.open("rb") as f:
        for schema, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            out.setdefault(channel.topic, []).append((schema.name, msg))
    return out


def test_every_topic_is_in_the_bag_with_its_type_and_the_room_and_rirs_are_what_the_mission_had(recorded):
    folder, res, rirs = recorded
    got = mcap_messages(folder)
    assert set(got) == set(convert.TOPICS)
    for topic, msgs in got.items():
        assert {name for name, _ in msgs} == {convert.TOPICS[topic]}, topic
    assert len(got["/roomhear/rirs"]) == len(rirs)  # one per measurement (an averaged one holds its mean)
    for (_, msg), want in zip(got["/roomhear/rirs"], rirs, strict=True):
        samples = np.asarray(msg.samples, dtype=np.float32).reshape(-1, msg.samples_per_microphone)
        assert np.array_equal(samples, want.astype(np.float32))
    last = got["/roomhear/room"][-1][1]
    corners = np.array([[p.x, p.y] for p in last.polygon.points])
    assert corners == pytest.approx(np.array(res["corners"]), abs=1e-6)  # Point32: float32
    assert got["/roomhear/room"][0][1].polygon.points == []  # open, before the walls
    grid = got["/map"][-1][1]
    cells = np.asarray(grid.data).reshape(grid.info.height, grid.info.width)
    inside = (cells == 0).sum() * grid.info.resolution**2
    assert inside == pytest.approx(res["area_m2"], rel=0.05) and (cells == 100).any() and (cells == -1).any()
    rb = Recording(folder)  # and by rosbags: the same counts
    assert rb.counts == {t: len(m) for t, m in got.items()}
    calls = [(c["driver"], c["verb"]) for c in rb.calls]
    assert len(got["/odom"]) == len(got["/tf"]) == sum(d == "base" and v != "odometry_frame" for d, v in calls)
    assert len(got["/joint_states"]) == sum(d == "arms" for d, _ in calls)
    assert len(got["/rosout"]) >= res["stops"]


def test_replay_reanalyses_the_recording_to_the_recorded_map(recorded, tmp_path, capsys):
    folder, res, _ = recorded
    out = tmp_path / "again.json"
    assert main(["replay", str(folder), "--reanalyse", "--out", str(out)]) == 0
    again = json.loads(out.read_text())
    assert np.abs(np.array(again["corners"]) - np.array(res["corners"])).max() < 1e-9
    assert again["stops"] == res["stops"] and abs(again["height_m"] - res["height_m"]) < 1e-9


def test_a_replay_that_leaves_the_recorded_path_stops_saying_where(recorded, capsys):
    folder, _, _ = recorded
    assert main(["replay", str(folder), "--reanalyse", "--planner", "paper"]) == 2
    assert "arms.set asked" in capsys.readouterr().err


def test_a_recording_is_never_written_over_and_a_damaged_one_is_refused_by_name(recorded, tmp_path, capsys):
    folder, _, _ = recorded
    before = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    assert main(["mission", "--room", "6x5x3", "--seed", "1", "--planner", "fast", "--record", str(folder)]) == 2
    assert "never written over" in capsys.readouterr().err
    assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} == before
    cut = tmp_path / "cut"
    cut.mkdir()
    (bag,) = folder.glob("*.mcap")
    (cut / "metadata.yaml").write_text((folder / "metadata.yaml").read_text())
    (cut / bag.name).write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    assert main(["replay", str(cut), "--reanalyse"]) == 2
    err = capsys.readouterr().err
    assert bag.name in err


def test_the_urdf_has_the_joints_joint_states_names_with_the_arms_limits(tmp_path, capsys):
    from xml.etree import ElementTree as ET

    from roomhear_svc.contracts.messages import EXTENSION_MAX_M, EXTENSION_MIN_M

    out = tmp_path / "rig.urdf"
    assert main(["urdf", "--mic-height", "0.7", "--out", str(out)]) == 0
    robot = ET.parse(out).getroot()
    joints = {j.get("name"): j for j in robot.iter("joint")}
    links = {link.get("name") for link in robot.iter("link")}
    moving = [n for n, j in joints.items() if j.get("type") != "fixed"]
    assert moving == list(convert.JOINTS)
    assert joints["turret"].get("type") == "continuous"
    for k in range(4):
        lim = joints[f"arm_{k}"].find("limit")
        assert (float(lim.get("lower")), float(lim.get("upper"))) == (EXTENSION_MIN_M, EXTENSION_MAX_M)
        assert f"microphone_{k}" in links
    assert joints["loudspeaker_mount"].find("origin").get("xyz") == "0 0 0.7"
    for j in joints.values():  # a tree: every joint's links exist
        assert j.find("parent").get("link") in links and j.find("child").get("link") in links
    assert main(["urdf", "--mic-height", "-1"]) == 2 and "--mic-height" in capsys.readouterr().err
