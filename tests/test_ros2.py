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
    marks = {(mk.ns, mk.id): mk for mk in got["/roomhear/markers"][-1][1].markers}
    assert marks[("", 0)].action == 3  # DELETEALL: each array replaces the last
    sides = [marks[("walls", i)] for i in range(len(res["walls"]))]
    ends = np.array([[p.x, p.y] for mk in sides for p in mk.points])
    assert len(ends) == 2 * len(res["walls"])
    assert np.min(np.linalg.norm(ends[:, None] - np.array(res["corners"])[None], axis=2), axis=1).max() < 1e-9
    assert len(marks[("stops", 0)].points) == res["stops"] and len(marks[("image_sources", 0)].points) == len(
        res["clusters"]
    )
    assert {marks[("wall_labels", i)].text for i in range(len(res["walls"]))} == {
        f"wall {i}: {len(w['confirmations'])} stops, support {w['support']}" for i, w in enumerate(res["walls"])
    }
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


# --- the live view ---------------------------------------------------------------------------
def _frames(ws, until: float) -> list:
    import time

    out = []
    while time.monotonic() < until:
        try:
            out.append(ws.recv(timeout=max(0.01, until - time.monotonic())))
        except TimeoutError:
            break
    return out


def test_the_live_view_streams_the_robot_as_ros2_cdr_to_a_foxglove_client_and_its_estop_halts_a_driver():
    """A Foxglove client (subprotocol foxglove.sdk.v1) sees every topic advertised with its ROS 2 message
    definition, gets the base's pose as nav_msgs/Odometry (CDR) and, subscribing late, the room the map
    read gave; publishing on /roomhear/estop trips a driver's latch as `roomhear estop` does."""
    import struct
    import time

    from websockets.sync.client import connect

    from drivers.service import Safety
    from roomhear_svc import transport
    from roomhear_svc.contracts import keys
    from roomhear_svc.contracts.lifecycle import bring_up
    from roomhear_svc.contracts.messages import Pose2D
    from roomhear_svc.contracts.planner import MapSnapshot
    from roomhear_svc.registry import create
    from roomhear_svc.ros2.live import LIVE, LiveView
    from tests.services import free_port

    room = [[-1.0, -2.0], [5.0, -2.0], [5.0, 3.0], [-1.0, 3.0]]
    snap = MapSnapshot(status="success", stops=3, measurements=30, walls=[], corners=room,
                       dimensions=[6.0, 5.0, 6.0, 5.0], trajectory=[])  # fmt: skip
    ep = f"tcp/127.0.0.1:{free_port()}"
    store = convert.typestore()
    with (
        transport.session(transport.config("router", listen=[ep])),
        transport.session(transport.config("client", [ep])) as s,
    ):
        planner = s.declare_queryable(keys.map_("rh1"), lambda q: q.reply(q.key_expr, snap.wire()))
        world = create("world", "sim", WORLD)
        arms = create("arms", "sim", {}, world)
        bring_up(arms)
        safety = Safety("arms", "rh1", arms)
        estop_sub = s.declare_subscriber(keys.estop("rh1"), safety.on_estop)
        time.sleep(0.2)
        try:
            with (
                LiveView(s, "rh1", port=0) as view,
                connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.sdk.v1"]) as ws,
            ):
                hello = [json.loads(f) for f in _frames(ws, time.monotonic() + 1.5) if isinstance(f, str)]
                chans = {c["topic"]: c for h in hello if h["op"] == "advertise" for c in h["channels"]}
                assert set(chans) == set(LIVE)
                assert chans["/odom"]["schemaEncoding"] == "ros2msg" and chans["/odom"]["encoding"] == "cdr"
                assert chans["/odom"]["schema"] == store.generate_msgdef("nav_msgs/msg/Odometry", ros_version=2)[0]
                sub = [
                    {"id": 1, "channelId": chans["/odom"]["id"]},
                    {"id": 2, "channelId": chans["/roomhear/room"]["id"]},
                ]
                ws.send(json.dumps({"op": "subscribe", "subscriptions": sub}))
                time.sleep(0.3)
                s.put(keys.verb("rh1", "base", "state"), Pose2D(x_m=1.5, y_m=-0.5, heading_rad=0.3).model_dump_json())
                got = {}
                for f in _frames(ws, time.monotonic() + 2.0):
                    if isinstance(f, bytes) and f[0] == 1:
                        (sid,) = struct.unpack_from("<I", f, 1)
                        got[sid] = f[13:]  # opcode, subscription id, log time (ns)
                    if len(got) == 2:
                        break
                odom = store.deserialize_cdr(got[1], "nav_msgs/msg/Odometry")
                assert (odom.pose.pose.position.x, odom.pose.pose.position.y) == pytest.approx((1.5, -0.5))
                assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
                poly = store.deserialize_cdr(got[2], "geometry_msgs/msg/PolygonStamped")
                flat = [c for p in poly.polygon.points for c in (p.x, p.y)]
                assert flat == pytest.approx(np.ravel(room))  # latched: sent to a viewer that subscribed late
                assert not safety.tripped.is_set()
                estop = {"id": 9, "topic": "/roomhear/estop", "encoding": "json", "schemaName": "std_msgs/msg/Empty"}
                ws.send(json.dumps({"op": "advertise", "channels": [estop]}))
                time.sleep(0.3)
                ws.send(b"\x01" + struct.pack("<I", 9) + b"{}")
                deadline = time.monotonic() + 3.0
                while not safety.tripped.is_set():
                    assert time.monotonic() < deadline, "the viewer's estop did not reach the driver"
                    time.sleep(0.01)
                assert view.estops == 1
                time.sleep(0.2)
                assert arms.lifecycle == "estopped"  # halted by its latch's halter thread
        finally:
            estop_sub.undeclare()
            planner.undeclare()
            safety.close()


def test_the_foxglove_layout_shows_only_topics_the_live_view_streams():
    import re

    from roomhear_svc.ros2.live import LIVE

    layout = json.loads((Path(__file__).resolve().parent.parent / "deploy" / "foxglove" / "roomhear.json").read_text())
    panels = layout["configById"]
    assert {p.split("!")[0] for p in panels} == {"3D", "Plot", "RosOut"}
    plotted = [p["value"] for k, v in panels.items() if k.startswith("Plot!") for p in v["paths"]]
    assert "/roomhear/rirs.samples" in plotted  # the RIR plot
    used = set(panels["3D!roomhear"]["topics"]) | {re.match(r"(/[^.]+)", v)[1] for v in plotted}
    assert used <= set(LIVE) and "/rosout" in LIVE


def test_a_recording_served_to_a_viewer_ends_on_its_last_map_and_a_viewers_estop_stops_nothing(recorded):
    """`replay --serve`: the recording's topics through the live view's server, the latched ones held for
    a viewer that connects after the end; with no robot behind it, an estop is only reported."""
    import struct
    import time

    from websockets.sync.client import connect

    from roomhear_svc.ros2.live import LiveView

    folder, res, _ = recorded
    store = convert.typestore()
    with LiveView(None, "replay", port=0) as view:
        sent = view.play(folder, speed=0)
        assert sent == sum(n for t, n in Recording(folder).counts.items() if t != "/roomhear/calls")
        with connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            hello = [json.loads(f) for f in _frames(ws, time.monotonic() + 1.0) if isinstance(f, str)]
            chans = {c["topic"]: c["id"] for h in hello if h["op"] == "advertise" for c in h["channels"]}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": chans["/roomhear/room"]}]}))
            frames = [f for f in _frames(ws, time.monotonic() + 1.5) if isinstance(f, bytes) and f[0] == 1]
            poly = store.deserialize_cdr(frames[0][13:], "geometry_msgs/msg/PolygonStamped")
            flat = [c for p in poly.polygon.points for c in (p.x, p.y)]
            assert flat == pytest.approx(np.ravel(res["corners"]), abs=1e-6)
            estop = {"id": 9, "topic": "/roomhear/estop", "encoding": "json", "schemaName": "std_msgs/msg/Empty"}
            ws.send(json.dumps({"op": "advertise", "channels": [estop]}))
            time.sleep(0.3)
            ws.send(b"\x01" + struct.pack("<I", 9) + b"{}")
            deadline = time.monotonic() + 3.0
            while view.estops == 0:
                assert time.monotonic() < deadline
                time.sleep(0.01)


# --- the ROS 2 bridge --------------------------------------------------------------------------
def test_the_bridge_publishes_as_rmw_zenoh_does_and_a_late_ros2_subscriber_still_gets_the_map():
    """An rmw_zenoh subscriber emulated from rmw_zenoh's design document (docs/design.md): the data key
    `<domain>/<topic>/<dds type>/<RIHS01 hash>`, the 33-byte attachment, the NN and MP liveliness tokens,
    and /map transient-local: a subscriber that joins after it was published still receives it. Two
    Zenoh networks side by side on one machine: the robot's and the ROS 2 one's (each its own router)."""
    import struct
    import time

    import zenoh.ext
    from rosbags.typesys import Stores, get_typestore

    from roomhear_svc import transport
    from roomhear_svc.contracts import keys
    from roomhear_svc.contracts.messages import Pose2D
    from roomhear_svc.contracts.planner import MapSnapshot
    from roomhear_svc.ros2.bridge import Ros2Bridge, ros_config
    from roomhear_svc.ros2.live import Tap
    from tests.services import free_port

    jazzy = get_typestore(Stores.ROS2_JAZZY)
    assert jazzy.hash_rihs01("std_msgs/msg/String") == (  # the value rmw_zenoh's design document quotes
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )
    grid_hash = jazzy.hash_rihs01("nav_msgs/msg/OccupancyGrid")
    map_key = f"0/map/nav_msgs::msg::dds_::OccupancyGrid_/{grid_hash}"  # written from the design document
    odom_key = f"0/odom/nav_msgs::msg::dds_::Odometry_/{jazzy.hash_rihs01('nav_msgs/msg/Odometry')}"
    room = [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]
    snap = MapSnapshot(status="success", stops=2, measurements=20, walls=[], corners=room,
                       dimensions=[4.0, 3.0, 4.0, 3.0], trajectory=[])  # fmt: skip
    robot_ep, ros_ep = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    with (
        transport.session(transport.config("router", listen=[robot_ep])),
        transport.session(transport.config("router", listen=[ros_ep])),
        transport.session(transport.config("client", [robot_ep])) as robot,
        transport.session(transport.config("client", [robot_ep])) as bridge_side,
        transport.session(ros_config(ros_ep)) as ros,
        transport.session(ros_config(ros_ep)) as ros_user,
    ):
        planner = robot.declare_queryable(keys.map_("rh1"), lambda q: q.reply(q.key_expr, snap.wire()))
        odom: list = []
        early = ros_user.declare_subscriber(odom_key, lambda s: odom.append(s))
        time.sleep(0.3)
        bridge = Ros2Bridge(ros, domain=0, distro="jazzy")
        tap = Tap(bridge_side, "rh1", bridge.emit)
        try:
            time.sleep(1.0)  # the map read at start, published on /map
            robot.put(keys.verb("rh1", "base", "state"), Pose2D(x_m=0.5, y_m=1.0, heading_rad=0.1).model_dump_json())
            deadline = time.monotonic() + 3.0
            while not odom and time.monotonic() < deadline:
                time.sleep(0.02)
            (sample,) = odom[:1]
            att = sample.attachment.to_bytes()
            assert len(att) == 33
            seq, stamp, gid_len = struct.unpack_from("<qqB", att)
            assert seq >= 1 and abs(stamp - time.time_ns()) < 5e9 and gid_len == 16
            msg = jazzy.deserialize_cdr(sample.payload.to_bytes(), "nav_msgs/msg/Odometry")
            assert (msg.pose.pose.position.x, msg.pose.pose.position.y) == pytest.approx((0.5, 1.0))

            got: list = []  # a late joiner: it subscribes after /map was published
            late = zenoh.ext.declare_advanced_subscriber(
                ros_user, map_key, lambda s: got.append(s),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
            )  # fmt: skip
            deadline = time.monotonic() + 5.0
            while not got and time.monotonic() < deadline:
                time.sleep(0.02)
            assert got, "a late subscriber did not get the latched /map"
            grid = jazzy.deserialize_cdr(got[0].payload.to_bytes(), "nav_msgs/msg/OccupancyGrid")
            assert grid.info.resolution == pytest.approx(0.05) and (grid.data == 0).sum() > 0

            zid = str(ros.info.zid())
            node = f"@ros2_lv/0/{zid}/0/0/NN/%/%/roomhear"
            deadline = time.monotonic() + 6.0  # a liveliness query answers what has reached it: ask again
            while True:
                got_tokens = ros_user.liveliness().get("@ros2_lv/0/**", timeout=2.0)
                tokens = [str(r.ok.key_expr) for r in got_tokens if r.ok]
                if node in tokens or time.monotonic() > deadline:
                    break
            assert node in tokens, "\n".join(tokens)  # whole, for the log (pytest shortens a list)
            mp = [t.split("/") for t in tokens if "/MP/" in t]
            by_topic = {p[9]: p for p in mp}
            assert by_topic["%map"][10:12] == ["nav_msgs::msg::dds_::OccupancyGrid_", grid_hash]
            assert by_topic["%map"][12].split(":")[1] == "1"  # durability: transient local
            assert by_topic["%odom"][12].split(":")[1] == ""  # volatile, the default
            late.undeclare()
        finally:
            tap.close()
            bridge.close()
            early.undeclare()
            planner.undeclare()


def test_the_bridge_refuses_an_unknown_distro_or_domain_and_says_humble_has_no_type_hashes():
    from roomhear_svc.ros2.bridge import dds_type, type_hash

    assert dds_type("nav_msgs/msg/OccupancyGrid") == "nav_msgs::msg::dds_::OccupancyGrid_"
    assert type_hash("nav_msgs/msg/OccupancyGrid", "humble") == "TypeHashNotSupported"
    with pytest.raises(ValueError, match="--distro: one of jazzy, humble, got 'rolling'"):
        type_hash("nav_msgs/msg/OccupancyGrid", "rolling")
