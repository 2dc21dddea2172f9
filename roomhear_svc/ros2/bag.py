"""Missions recorded as rosbag2 directories (MCAP storage), and replayed from them.

A recording holds the ROS 2 topics of ``convert`` for the field's tools (Foxglove, ``ros2 bag``, RViz),
and ``/roomhear/calls``: every call the mission made to its drivers, request and reply, as JSON, the
measurements' samples in ``/roomhear/rirs``. Replay answers the same calls from the recording, so
``run_mission`` itself re-runs on it (the code a rig runs, no driver): the same planner and config give
the recorded mission's map, to the float32 rounding of the samples. A planner that asks for something
else than the recording holds (another move, another arm setting) stops the replay, saying where.
"""

from __future__ import annotations

import json
import threading
import time
from collections import defaultdict, deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from roomhear_svc.contracts.messages import (
    ArmsSet,
    ArmsState,
    BaseMove,
    BaseMoveResult,
    Measurement,
    MeasureRequest,
    Pose2D,
)
from roomhear_svc.contracts.protocols import Arms, Audio, Base
from roomhear_svc.mission import Counters, map_snapshot
from roomhear_svc.ros2 import convert

SCHEMA = "roomhear.calls/1"
# Moves and arm settings the replayed planner asks for, from samples rounded to float32, differ from the
# recorded ones by ~1e-11 m; a different decision differs by centimetres.
REQUEST_TOL = 1e-6


class ReplayDiverged(RuntimeError):
    """The replayed mission asked for something the recording does not hold."""


class BagRecorder:
    """Writes a mission, as it runs, into a new rosbag2 directory (``rirs=False``: no samples, no replay).
    ``cfg=None``: a recording beside services, which sees the topics but not the driver calls."""

    def __init__(self, path: str | Path, cfg: Any, rirs: bool = True) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise ValueError(f"--record: {self.path} exists; a recording is never written over (give a new folder)")
        self.rirs = rirs
        self._lock = threading.Lock()
        self._writer = Writer(self.path, version=8, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        store = convert.typestore()
        self._conn = {
            topic: self._writer.add_connection(topic, msgtype, typestore=store)
            for topic, msgtype in convert.TOPICS.items()
            if rirs or topic != "/roomhear/rirs"
        }
        self.n_rirs = 0
        self.arms_state: ArmsState | None = None
        self._corners: list[list[float]] | None = None
        self._marked: tuple[int, int, list[list[float]]] | None = None
        if cfg is not None:
            self.call("mission", "config", cfg.model_dump(mode="json"), {"rirs": rirs})

    def write(self, topic: str, make: Callable[[int], Any]) -> None:
        with self._lock:
            ns = time.time_ns()
            self._writer.write(self._conn[topic], ns, convert.cdr(make(ns)))

    def call(self, driver: str, verb: str, request: Any, reply: Any) -> None:
        doc = {"schema": SCHEMA, "driver": driver, "verb": verb, "request": request, "reply": reply}
        self.write("/roomhear/calls", lambda _: convert.string(json.dumps(doc)))

    def pose(self, p: Pose2D) -> None:
        a = p.as_array()
        self.write("/tf", lambda ns: convert.tf(ns, a))
        self.write("/odom", lambda ns: convert.odometry(ns, a))

    def arms(self, st: ArmsState) -> None:
        self.arms_state = st
        self.write("/joint_states", lambda ns: convert.joint_state(ns, st.rotation_rad, st.extensions_m))

    def measurement(self, req: MeasureRequest, m: Measurement) -> None:
        meta = {
            "fs_hz": m.fs_hz,
            "mics_m": np.asarray(m.mics_m).tolist(),
            "t0_s": m.t0_s,
            "timestamp_s": m.timestamp_s,
            "seq": m.seq,
            "averages": m.averages,
            "rirs": self.n_rirs if self.rirs else None,
            "shape": list(np.shape(m.rirs)),
        }
        if self.rirs:
            st = self.arms_state
            rot, ext = (st.rotation_rad, st.extensions_m) if st else (0.0, [])
            self.write("/roomhear/rirs", lambda ns: convert.rirs(ns, m, rot, ext))
            self.n_rirs += 1
        self.call("audio", "measure", req.model_dump(mode="json"), meta)

    def observer(self, planner: Any, log: Any) -> None:
        """After every observation: the markers (when a stop or a wall is added), the room (once its
        corners change), /map once it is closed."""
        m = planner.map
        poly = m.polygon
        corners = poly.corners.tolist() if poly is not None else []
        seen = (len(m.stops), len(m.confirmed), corners)
        if seen != self._marked:
            self._marked = seen
            snap = map_snapshot(planner, [], Counters(), "")
            self.write("/roomhear/markers", lambda ns: convert.markers(ns, snap.walls, corners, snap.stop_poses,
                                                                       snap.images))  # fmt: skip
        if corners == self._corners:
            return
        self._corners = corners
        self.write("/roomhear/room", lambda ns: convert.room(ns, corners))
        if corners:
            self.write("/map", lambda ns: convert.occupancy(ns, corners))

    def progress(self, line: str) -> None:
        print(line)
        self.write("/rosout", lambda ns: convert.log(ns, line))

    def wrap(self, base: Base, arms: Arms, audio: Audio) -> tuple[Base, Arms, Audio]:
        return _RecBase(base, self), _RecArms(arms, self), _RecAudio(audio, self)

    def close(self) -> None:
        with self._lock:
            self._writer.close()

    def __enter__(self) -> BagRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _RecBase:
    def __init__(self, inner: Base, rec: BagRecorder) -> None:
        self.inner, self.rec = inner, rec

    def pose(self) -> Pose2D:
        p = self.inner.pose()
        self.rec.call("base", "pose", None, p.model_dump(mode="json"))
        self.rec.pose(p)
        return p

    def move(self, cmd: BaseMove) -> BaseMoveResult:
        r = self.inner.move(cmd)
        self.rec.call("base", "move", cmd.model_dump(mode="json"), r.model_dump(mode="json"))
        self.rec.pose(r.odometry)
        return r

    def stop(self) -> None:
        self.inner.stop()

    def odometry_frame(self) -> str:
        f = self.inner.odometry_frame()
        self.rec.call("base", "odometry_frame", None, f)
        return f


class _RecArms:
    def __init__(self, inner: Arms, rec: BagRecorder) -> None:
        self.inner, self.rec = inner, rec

    def set(self, cmd: ArmsSet) -> ArmsState:
        st = self.inner.set(cmd)
        self.rec.call("arms", "set", cmd.model_dump(mode="json"), st.model_dump(mode="json"))
        self.rec.arms(st)
        return st

    def state(self) -> ArmsState:
        st = self.inner.state()
        self.rec.call("arms", "state", None, st.model_dump(mode="json"))
        self.rec.arms(st)
        return st

    def stop(self) -> None:
        self.inner.stop()


class _RecAudio:
    def __init__(self, inner: Audio, rec: BagRecorder) -> None:
        self.inner, self.rec = inner, rec

    def measure(self, req: MeasureRequest, started: Callable[[], None] | None = None) -> Measurement:
        m = self.inner.measure(req, started)
        self.rec.measurement(req, m)
        return m


class Recording:
    """A recording read back: the mission's config, its calls in order, the samples."""

    def __init__(self, path: str | Path) -> None:
        from rosbags.highlevel import AnyReader

        self.path = Path(path)
        if not (self.path / "metadata.yaml").exists():
            raise ValueError(f"replay: {self.path} is not a rosbag2 recording (no metadata.yaml)")
        self.calls: list[dict[str, Any]] = []
        self.samples: list[np.ndarray] = []
        self.counts: dict[str, int] = defaultdict(int)
        try:
            self._read(AnyReader)
        except Exception as exc:  # noqa: BLE001  (whatever the reader says of a damaged file, said with its name)
            files = ", ".join(p.name for p in sorted(self.path.glob("*.mcap"))) or "no .mcap file"
            last = f"after {len(self.calls)} calls" if self.calls else "before any roomhear call"
            raise ValueError(f"replay: {self.path} ({files}) cannot be read {last}: {exc}") from None
        if not self.calls and self.counts:
            raise ValueError(
                f"replay: {self.path} was recorded beside services (roomhear record): it holds the topics, not "
                "the driver calls a replay answers from; record with roomhear mission --record to replay"
            )
        if not self.calls or self.calls[0]["verb"] != "config" or self.calls[0].get("schema") != SCHEMA:
            raise ValueError(f"replay: {self.path} holds no roomhear mission ({SCHEMA} calls)")
        self.config: dict[str, Any] = self.calls[0]["request"]
        self.has_rirs: bool = self.calls[0]["reply"]["rirs"]

    def _read(self, reader_type: Any) -> None:
        with reader_type([self.path], default_typestore=convert.typestore()) as reader:
            for conn, _, raw in reader.messages():
                self.counts[conn.topic] += 1
                if conn.topic not in ("/roomhear/calls", "/roomhear/rirs"):
                    continue
                msg: Any = reader.deserialize(raw, conn.msgtype)
                if conn.topic == "/roomhear/calls":
                    self.calls.append(json.loads(msg.data))
                else:
                    per_mic = msg.samples_per_microphone
                    self.samples.append(np.asarray(msg.samples, dtype=np.float64).reshape(-1, per_mic))

    def backends(self) -> tuple[Base, Arms, Audio]:
        if not self.has_rirs:
            raise ValueError(f"replay: {self.path} was recorded with --rirs off: there is nothing to re-analyse")
        queues: dict[tuple[str, str], deque[dict[str, Any]]] = defaultdict(deque)
        for c in self.calls[1:]:
            queues[(c["driver"], c["verb"])].append(c)
        return _ReplayBase(queues), _ReplayArms(queues), _ReplayAudio(queues, self.samples)


class _Replay:
    def __init__(self, queues: dict[tuple[str, str], deque[dict[str, Any]]]) -> None:
        self.queues = queues

    def next(self, driver: str, verb: str, request: Any) -> Any:
        q = self.queues[(driver, verb)]
        if not q:
            raise ReplayDiverged(f"replay: the mission asks {driver}.{verb} once more than it did when recorded")
        c = q.popleft()
        if not _same(c["request"], request):
            raise ReplayDiverged(f"replay: {driver}.{verb} asked {request}, the recording has {c['request']}")
        return c["reply"]


def _same(a: Any, b: Any, tol: float = REQUEST_TOL) -> bool:
    """One request, recorded and asked again: equal, floats within ``tol`` (the samples are float32)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k], tol) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y, tol) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, int | float) and isinstance(b, int | float) and abs(a - b) <= tol
    return bool(a == b)


class _ReplayBase(_Replay):
    def pose(self) -> Pose2D:
        return Pose2D.model_validate(self.next("base", "pose", None))

    def move(self, cmd: BaseMove) -> BaseMoveResult:
        return BaseMoveResult.model_validate(self.next("base", "move", cmd.model_dump(mode="json")))

    def stop(self) -> None:
        pass

    def odometry_frame(self) -> str:
        return str(self.next("base", "odometry_frame", None))


class _ReplayArms(_Replay):
    def set(self, cmd: ArmsSet) -> ArmsState:
        return ArmsState.model_validate(self.next("arms", "set", cmd.model_dump(mode="json")))

    def state(self) -> ArmsState:
        return ArmsState.model_validate(self.next("arms", "state", None))

    def stop(self) -> None:
        pass


class _ReplayAudio(_Replay):
    def __init__(self, queues: dict[tuple[str, str], deque[dict[str, Any]]], samples: list[np.ndarray]) -> None:
        super().__init__(queues)
        self.samples = samples

    def measure(self, req: MeasureRequest, started: Callable[[], None] | None = None) -> Measurement:
        meta = self.next("audio", "measure", req.model_dump(mode="json"))
        if started is not None:
            started()
        return Measurement(
            fs_hz=meta["fs_hz"],
            rirs=self.samples[meta["rirs"]],
            mics_m=np.asarray(meta["mics_m"], dtype=float),
            t0_s=meta["t0_s"],
            timestamp_s=meta["timestamp_s"],
            seq=meta["seq"],
            averages=meta["averages"],
        )
