"""The live view and the recorder beside services: a robot heard over Zenoh, as ROS 2 messages.

``roomhear view --connect EP [--port 8765]``: a Foxglove WebSocket server. It listens to the robot
over Zenoh (``Tap``: the base's and the arms' state, the RIRs, the planner's progress, the map) and
logs what it hears through ``convert``, the conversion layer recordings use, on foxglove-sdk channels: ROS 2 message
definitions (``ros2msg``) and CDR payloads, so Foxglove or Lichtblick shows them as it shows a ROS 2 bag.
The room, ``/map`` and the joints are sent again to a viewer that subscribes later (a Foxglove server
keeps no history), and the map is read once at start, so an idle robot shows its last map.

``roomhear record --connect EP --out DIR``: the same topics into a rosbag2 directory (``ServiceRecorder``).

The viewer may publish on ``/roomhear/estop`` (any encoding, any payload): that is an emergency
stop, the same sample ``roomhear estop`` puts on ``roomhear/<robot>/estop``. A viewer cannot re-arm.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import foxglove
from foxglove.websocket import Capability, ServerListener

from roomhear_svc import transport
from roomhear_svc.contracts import keys
from roomhear_svc.contracts.messages import ArmsState, MeasurementWire, Pose2D
from roomhear_svc.contracts.planner import MapSnapshot, Progress
from roomhear_svc.contracts.status import MissionStatus
from roomhear_svc.ros2 import convert

log = logging.getLogger("roomhear.view")
ESTOP_TOPIC = "/roomhear/estop"
LIVE = [t for t in convert.TOPICS if t != "/roomhear/calls"]
LATCHED = ("/roomhear/room", "/map", "/roomhear/markers", "/joint_states", "/tf", "/odom")


class Tap:
    """A robot heard over Zenoh, as ROS 2 messages: ``emit(topic, make)`` for each, ``make(ns)`` building it.

    The base's and the arms' state publications, the audio driver's RIRs (with the arms' last state),
    the planner's progress and, at start and after every progress, the map (the room and ``/map``, when
    they change). ``rirs=False``: the samples are not subscribed to at all.
    """

    def __init__(self, session: Any, robot: str, emit: Callable[[str, Callable[[int], Any]], None],
                 rirs: bool = True) -> None:  # fmt: skip
        self.s, self.robot, self.emit = session, robot, emit
        self._lock = threading.Lock()
        self._reading = threading.Lock()
        self._corners: list[list[float]] | None = None
        self._marked: tuple[int, int, list[list[float]]] | None = None
        self.arms: ArmsState | None = None
        self.rirs_heard = 0
        self.ended = threading.Event()  # a progress said a mission ended (success, failed, abandoned)
        subs = [
            (keys.verb(robot, "base", "state"), self._on_pose),
            (keys.verb(robot, "arms", "state"), self._on_arms),
            (keys.verb(robot, "planner", "progress"), self._on_progress),
        ]
        if rirs:
            subs.append((keys.verb(robot, "audio", "rirs"), self._on_rirs))
        self._subs = [session.declare_subscriber(k, f) for k, f in subs]
        self._maps = threading.Thread(target=self._read_map, name="tap/map", daemon=True)
        self._maps.start()

    def _on_pose(self, sample: Any) -> None:
        a = Pose2D.model_validate_json(sample.payload.to_bytes()).as_array()
        self.emit("/tf", lambda ns: convert.tf(ns, a))
        self.emit("/odom", lambda ns: convert.odometry(ns, a))

    def _on_arms(self, sample: Any) -> None:
        st = ArmsState.model_validate_json(sample.payload.to_bytes())
        self.arms = st
        self.emit("/joint_states", lambda ns: convert.joint_state(ns, st.rotation_rad, st.extensions_m))

    def _on_rirs(self, sample: Any) -> None:
        if sample.attachment is None:
            return
        m = MeasurementWire.decode(sample.attachment.to_bytes(), sample.payload.to_bytes())
        st = self.arms
        rot, ext = (st.rotation_rad, st.extensions_m) if st is not None else (0.0, [])
        self.rirs_heard += 1
        self.emit("/roomhear/rirs", lambda ns: convert.rirs(ns, m, rot, ext))

    def _on_progress(self, sample: Any) -> None:
        p = Progress.model_validate_json(sample.payload.to_bytes())
        if p.status != "idle" and not MissionStatus(p.status).resumable:
            self.ended.set()
        line = f"{p.status}: {p.stops} stops, {p.measurements} sweeps, {p.walls} walls" + (
            f" (paused: {p.paused_reason})" if p.paused_reason else ""
        )
        self.emit("/rosout", lambda ns: convert.log(ns, line))
        threading.Thread(target=self._read_map, name="tap/map", daemon=True).start()  # not in Zenoh's thread

    def _read_map(self) -> None:
        """One read at a time: each reads the map as it is when its turn comes, so none shows an older one."""
        with self._reading:
            try:
                for reply in self.s.get(keys.map_(self.robot), timeout=5.0):
                    if reply.ok is not None:
                        self.show_map(MapSnapshot.model_validate_json(reply.ok.payload.to_bytes()))
                        return
            except Exception as exc:  # a tap that cannot read the map passes on the rest
                log.warning("map: %s", exc)

    def show_map(self, snap: MapSnapshot) -> None:
        """The room polygon (empty while open) and ``/map`` once it is closed, each when it changes."""
        seen = (len(snap.stop_poses), len(snap.walls), snap.corners)
        with self._lock:
            if seen == self._marked:
                return
            self._marked = seen
            fresh_room = snap.corners != self._corners
            self._corners = snap.corners
        corners = snap.corners
        self.emit(
            "/roomhear/markers", lambda ns: convert.markers(ns, snap.walls, corners, snap.stop_poses, snap.images)
        )
        if not fresh_room:
            return
        self.emit("/roomhear/room", lambda ns: convert.room(ns, corners))
        if corners:
            self.emit("/map", lambda ns: convert.occupancy(ns, corners))

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._maps.join(6.0)


class LiveView:
    """Zenoh in, Foxglove out. ``port=0``: the system picks a free one (``self.port``). ``session=None``:
    no robot (``play`` feeds it a recording; a viewer's estop then has nothing to stop, and says so)."""

    def __init__(self, session: Any, robot: str, host: str = "127.0.0.1", port: int = 8765) -> None:
        self.s, self.robot = session, robot
        self._lock = threading.Lock()
        self._last: dict[str, bytes] = {}  # topic -> its last message (CDR), for late subscribers
        self.estops = 0
        store = convert.typestore()
        self.ctx = foxglove.Context()
        self.channels = {}
        for topic in LIVE:
            msgtype = convert.TOPICS[topic]
            text, _ = store.generate_msgdef(msgtype, ros_version=2)
            schema = foxglove.Schema(name=msgtype, encoding="ros2msg", data=text.encode())
            self.channels[topic] = foxglove.Channel(topic, schema=schema, message_encoding="cdr", context=self.ctx)
        self._by_id = {ch.id(): topic for topic, ch in self.channels.items()}
        self.server = foxglove.start_server(
            name=f"roomhear {robot}",
            host=host,
            port=port,
            capabilities=[Capability.ClientPublish],
            supported_encodings=["json", "cdr"],
            server_listener=_Listener(self),
            context=self.ctx,
        )
        self.port = self.server.port
        self.tap = Tap(session, robot, self._log) if session is not None else None

    def _log(self, topic: str, make: Callable[[int], Any]) -> None:
        ns = time.time_ns()
        self.log_cdr(topic, convert.cdr(make(ns)), ns)

    def log_cdr(self, topic: str, data: bytes, ns: int) -> None:
        with self._lock:
            if topic in LATCHED:
                self._last[topic] = data
        self.channels[topic].log(data, log_time=ns)

    def play(self, folder: str | Path, speed: float = 1.0, stop: threading.Event | None = None) -> int:
        """A recording's topics at their recorded pace (``speed`` times; 0: at once), stamped now."""
        from rosbags.highlevel import AnyReader

        stop = stop or threading.Event()
        sent, first, t0 = 0, None, time.monotonic()
        with AnyReader([Path(folder)], default_typestore=convert.typestore()) as reader:
            for conn, ns, raw in reader.messages():
                if conn.topic not in self.channels:
                    continue  # /roomhear/calls: the driver calls, for replay only
                first = ns if first is None else first
                wait = (ns - first) / 1e9 / speed - (time.monotonic() - t0) if speed > 0 else 0.0
                if stop.wait(max(wait, 0.0)):
                    break
                self.log_cdr(conn.topic, bytes(raw), time.time_ns())
                sent += 1
        return sent

    # --- Foxglove in -----------------------------------------------------------------------
    def on_subscribe(self, channel_id: int) -> None:
        topic = self._by_id.get(channel_id)
        with self._lock:
            data = self._last.get(topic) if topic else None
        if topic is not None and data is not None:
            self.channels[topic].log(data, log_time=time.time_ns())  # latched, as ROS 2's transient local

    def on_estop(self) -> None:
        self.estops += 1
        if self.s is None:
            log.warning("emergency stop from the viewer: this is a replay, there is no robot to stop")
            return
        log.warning("emergency stop from the viewer")
        transport.send_estop(self.s, self.robot)

    def close(self) -> None:
        if self.tap is not None:
            self.tap.close()
        self.server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ServiceRecorder:
    """``roomhear record``: a robot's topics, heard beside its services, into a new rosbag2 directory.

    It holds what the live view shows (and the RIRs as float32 unless ``rirs=False``), not the driver
    calls a replay needs: those only a mission run with ``--record`` sees.
    """

    def __init__(self, session: Any, robot: str, path: str | Path, rirs: bool = True) -> None:
        from roomhear_svc.ros2.bag import BagRecorder

        self.bag = BagRecorder(path, None, rirs)
        self.tap = Tap(session, robot, self.bag.write, rirs)

    def close(self) -> None:
        self.tap.close()
        self.bag.close()

    def __enter__(self) -> ServiceRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Listener(ServerListener):
    """foxglove-sdk's server callbacks, handed to the view."""

    def __init__(self, view: LiveView) -> None:
        self.view = view
        self._estop_channels: set[tuple[int, int]] = set()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.view.on_subscribe(channel.id)

    def on_client_advertise(self, client: Any, channel: Any) -> None:
        if channel.topic == ESTOP_TOPIC:
            self._estop_channels.add((client.id, channel.id))

    def on_client_unadvertise(self, client: Any, client_channel_id: int) -> None:
        self._estop_channels.discard((client.id, client_channel_id))

    def on_message_data(self, client: Any, client_channel_id: int, data: bytes) -> None:
        if (client.id, client_channel_id) in self._estop_channels:
            self.view.on_estop()
