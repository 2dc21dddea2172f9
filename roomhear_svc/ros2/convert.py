"""roomhear's state as ROS 2 messages: the one conversion layer behind recordings (and, later, the live
view and the bridge).

The ROS 2 types come from rosbags' type store (Humble's definitions); ``roomhear_msgs`` is loaded from
the ``.msg`` files of the ROS 2 package beside this module, the same files a ROS user builds, so the two
cannot drift. Frames: ``map`` is the robot's start frame (the map roomhear builds is in it), ``odom``
the odometry's, equal to ``map`` here (roomhear keeps its drift correction inside the planner),
``base_link`` the robot with the loudspeaker at its origin.
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

MSG_DIR = Path(__file__).resolve().parent / "roomhear_msgs" / "msg"
RIRS_TYPE = "roomhear_msgs/msg/RoomImpulseResponses"
JOINTS = ("turret", "arm_0", "arm_1", "arm_2", "arm_3")
GRID_M = 0.05  # /map's resolution
TOPICS = {
    "/tf": "tf2_msgs/msg/TFMessage",
    "/odom": "nav_msgs/msg/Odometry",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/roomhear/room": "geometry_msgs/msg/PolygonStamped",
    "/map": "nav_msgs/msg/OccupancyGrid",
    "/roomhear/markers": "visualization_msgs/msg/MarkerArray",
    "/roomhear/rirs": RIRS_TYPE,
    "/rosout": "rcl_interfaces/msg/Log",
    "/roomhear/calls": "std_msgs/msg/String",
}


@cache
def typestore() -> Any:
    """Humble's types and ``roomhear_msgs``, read from the package's own ``.msg`` files."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    for f in sorted(MSG_DIR.glob("*.msg")):
        store.register(get_types_from_msg(f.read_text(), f"roomhear_msgs/msg/{f.stem}"))
    return store


def _t(name: str) -> Any:
    return typestore().types[name]


def stamp(ns: int) -> Any:
    return _t("builtin_interfaces/msg/Time")(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(ns: int, frame: str) -> Any:
    return _t("std_msgs/msg/Header")(stamp=stamp(ns), frame_id=frame)


def _pose(x: float, y: float, heading: float) -> Any:
    pt = _t("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=0.0)
    q = _t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(heading / 2), w=math.cos(heading / 2))
    return _t("geometry_msgs/msg/Pose")(position=pt, orientation=q)


def _transform(ns: int, parent: str, child: str, x: float, y: float, heading: float) -> Any:
    v = _t("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=0.0)
    q = _t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(heading / 2), w=math.cos(heading / 2))
    tf = _t("geometry_msgs/msg/Transform")(translation=v, rotation=q)
    return _t("geometry_msgs/msg/TransformStamped")(header=header(ns, parent), child_frame_id=child, transform=tf)


def tf(ns: int, pose: np.ndarray) -> Any:
    """map -> odom (identity) and odom -> base_link at the odometry's pose."""
    return _t("tf2_msgs/msg/TFMessage")(
        transforms=[_transform(ns, "map", "odom", 0.0, 0.0, 0.0), _transform(ns, "odom", "base_link", *pose[:3])]
    )


def odometry(ns: int, pose: np.ndarray) -> Any:
    cov = np.zeros(36)
    twist = _t("geometry_msgs/msg/Twist")(
        linear=_t("geometry_msgs/msg/Vector3")(x=0.0, y=0.0, z=0.0),
        angular=_t("geometry_msgs/msg/Vector3")(x=0.0, y=0.0, z=0.0),
    )
    return _t("nav_msgs/msg/Odometry")(
        header=header(ns, "odom"),
        child_frame_id="base_link",
        pose=_t("geometry_msgs/msg/PoseWithCovariance")(pose=_pose(*pose[:3]), covariance=cov),
        twist=_t("geometry_msgs/msg/TwistWithCovariance")(twist=twist, covariance=cov.copy()),
    )


def joint_state(ns: int, rotation_rad: float, extensions_m: list[float]) -> Any:
    return _t("sensor_msgs/msg/JointState")(
        header=header(ns, "base_link"),
        name=list(JOINTS),
        position=np.array([rotation_rad, *extensions_m], dtype=np.float64),
        velocity=np.zeros(0),
        effort=np.zeros(0),
    )


def room(ns: int, corners: list[list[float]]) -> Any:
    """The room's corners in the map frame; an empty polygon while it is open."""
    pts = [_t("geometry_msgs/msg/Point32")(x=float(x), y=float(y), z=0.0) for x, y in corners]
    return _t("geometry_msgs/msg/PolygonStamped")(
        header=header(ns, "map"), polygon=_t("geometry_msgs/msg/Polygon")(points=pts)
    )


def occupancy(ns: int, corners: list[list[float]], margin_m: float = 0.5) -> Any:
    """Nav2's view at ``GRID_M``: the walls (100) around the inside (0), unknown (-1) beyond."""
    c = np.asarray(corners, dtype=float)
    lo = np.floor((c.min(axis=0) - margin_m) / GRID_M) * GRID_M
    width, height = (np.ceil((c.max(axis=0) + margin_m - lo) / GRID_M)).astype(int)
    ys, xs = np.mgrid[0:height, 0:width]
    pts = np.stack([lo[0] + (xs.ravel() + 0.5) * GRID_M, lo[1] + (ys.ravel() + 0.5) * GRID_M], axis=1)
    edges = np.roll(c, -1, axis=0) - c
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1) / np.linalg.norm(edges, axis=1)[:, None]  # outwards (ccw)
    outside = np.einsum("pkj,kj->pk", pts[:, None, :] - c[None], normals).max(axis=1)  # convex: its farthest line
    data = np.full(len(pts), -1, dtype=np.int8)
    data[outside <= 0] = 0
    data[np.abs(outside) <= GRID_M] = 100
    info = _t("nav_msgs/msg/MapMetaData")(
        map_load_time=stamp(ns),
        resolution=GRID_M,
        width=int(width),
        height=int(height),
        origin=_pose(lo[0], lo[1], 0.0),
    )
    return _t("nav_msgs/msg/OccupancyGrid")(header=header(ns, "map"), info=info, data=data)


WALL_HALF_M = 2.0  # an open room's wall is drawn this far either side of its point


def _marker(ns: int, space: str, i: int, kind: str, rgba: tuple[float, float, float, float], **kw: Any) -> Any:
    m = _t("visualization_msgs/msg/Marker")
    size = kw.pop("size", 0.05)
    return m(
        header=header(ns, "map"),
        ns=space,
        id=i,
        type=getattr(m, kind),
        action=m.ADD,
        pose=_pose(0.0, 0.0, 0.0),
        scale=_t("geometry_msgs/msg/Vector3")(x=size, y=size, z=size),
        color=_t("std_msgs/msg/ColorRGBA")(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
        lifetime=_t("builtin_interfaces/msg/Duration")(sec=0, nanosec=0),
        frame_locked=False,
        points=kw.pop("points", []),
        colors=[],
        texture_resource="",
        texture=_t("sensor_msgs/msg/CompressedImage")(header=header(ns, "map"), format="", data=np.zeros(0, np.uint8)),
        uv_coordinates=[],
        text=kw.pop("text", ""),
        mesh_resource="",
        mesh_file=_t("visualization_msgs/msg/MeshFile")(filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False,
    )


def markers(ns: int, walls: list[Any], corners: list[list[float]], stops: list[list[float]],
            images: list[list[float]]) -> Any:  # fmt: skip
    """RViz's and Foxglove's view of the map: each wall (its line, or the room's side once it is closed)
    with its confirmations, the stops, the image sources heard. A DELETEALL first: each array replaces
    the last."""
    pt = _t("geometry_msgs/msg/Point")
    m = _t("visualization_msgs/msg/Marker")
    clear = _marker(ns, "", 0, "CUBE", (0.0, 0.0, 0.0, 0.0))
    clear.action = m.DELETEALL
    out = [clear]
    closed = len(corners) >= 3
    for i, w in enumerate(walls):
        p, n = np.asarray(w.point, dtype=float), np.asarray(w.normal, dtype=float)
        t = np.array([-n[1], n[0]])
        ends = [p - WALL_HALF_M * t, p + WALL_HALF_M * t]
        if closed:  # the side between the two corners on this wall's line
            c = np.asarray(corners, dtype=float)
            on = c[np.abs((c - p) @ n) < 1e-3]
            ends = list(on[:2]) if len(on) >= 2 else ends
        views = len(w.confirmations)
        green = min(1.0, views / 3)
        line = [pt(x=float(e[0]), y=float(e[1]), z=0.0) for e in ends]
        out.append(_marker(ns, "walls", i, "LINE_LIST", (1.0 - green, green, 0.2, 1.0), points=line, size=0.04))
        mid = (ends[0] + ends[1]) / 2
        label = _marker(ns, "wall_labels", i, "TEXT_VIEW_FACING", (1.0, 1.0, 1.0, 1.0), size=0.15,
                        text=f"wall {i}: {views} stops, support {w.support}")  # fmt: skip
        label.pose = _pose(mid[0], mid[1], 0.0)
        out.append(label)
    if stops:
        places = [pt(x=float(s[0]), y=float(s[1]), z=0.0) for s in stops]
        out.append(_marker(ns, "stops", 0, "SPHERE_LIST", (0.2, 0.4, 1.0, 1.0), points=places, size=0.12))
    if images:
        heard = [pt(x=float(q[0]), y=float(q[1]), z=0.0) for q in images]
        out.append(_marker(ns, "image_sources", 0, "POINTS", (0.7, 0.2, 0.8, 1.0), points=heard, size=0.08))
    return _t("visualization_msgs/msg/MarkerArray")(markers=out)


def rirs(ns: int, m: Any, rotation_rad: float, extensions_m: list[float]) -> Any:
    """A ``Measurement`` as ``roomhear_msgs/RoomImpulseResponses`` (the samples as float32)."""
    r = np.asarray(m.rirs)
    mics = [_t("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=0.0) for x, y in np.asarray(m.mics_m)]
    return _t(RIRS_TYPE)(
        header=header(ns, "base_link"),
        sample_rate=float(m.fs_hz),
        t0=float(m.t0_s),
        averages=int(m.averages),
        microphones=mics,
        samples_per_microphone=int(r.shape[1]),
        samples=r.astype(np.float32).ravel(),
        turret=float(rotation_rad),
        extensions=np.asarray(extensions_m, dtype=np.float64),
    )


def log(ns: int, text: str, level: int = 20) -> Any:
    return _t("rcl_interfaces/msg/Log")(
        stamp=stamp(ns), level=level, name="roomhear", msg=text, file="", function="", line=0
    )


def string(text: str) -> Any:
    return _t("std_msgs/msg/String")(data=text)


def cdr(msg: Any) -> bytes:
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))
