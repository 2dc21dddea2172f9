"""The ROS 2 bridge: roomhear's topics published in rmw_zenoh's wire format, for ROS 2 machines using it.

``roomhear ros2-bridge --connect EP --ros-connect ROS_EP [--domain 0] [--distro jazzy|humble]``. It
hears the robot as the live view does (``live.Tap``) and publishes on the ROS 2 Zenoh network what an
rmw_zenoh publisher would (rmw_zenoh's design document, docs/design.md):

- data on ``<domain>/<topic>/<pkg>::msg::dds_::<Type>_/<type hash>``, CDR payloads, with an attachment
  of 33 bytes: the sequence number and the source timestamp (ns since the epoch), both int64
  little-endian, then the publisher GID's length (16) and the GID;
- liveliness tokens ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/...`` for the node (``NN``) and
  each publisher (``MP``), names mangled (``/`` -> ``%``), the QoS in rmw_zenoh's compact form;
- ``/map``, ``/roomhear/room`` and ``/roomhear/markers`` transient-local (latched): an advanced publisher
  with a one-sample cache, which a late rmw_zenoh subscriber's history query reaches.

Type hashes: RIHS01 (REP-2016) for Jazzy, computed by rosbags from Jazzy's definitions (a test pins
``std_msgs/msg/String``'s against the value rmw_zenoh's design document quotes); ``TypeHashNotSupported``
for Humble, which predates type hashes. The GID is this bridge's own (a hash of the publisher's token):
data reaches any subscriber either way; ``ros2 topic info --verbose`` may show another GID than rmw_zenoh
itself would derive.
"""

from __future__ import annotations

import hashlib
import struct
import threading
import time
from collections.abc import Callable
from functools import cache
from typing import Any

from roomhear_svc.ros2 import convert

DISTROS = ("jazzy", "humble")
LATCHED = ("/map", "/roomhear/room", "/roomhear/markers")
BRIDGED = [t for t in convert.TOPICS if t != "/roomhear/calls"]
VOLATILE_QOS = "::,10:,:,:,,"  # reliable, volatile, keep-last 10 (defaults are written empty)
LATCHED_QOS = ":1:,1:,:,:,,"  # reliable, transient-local, keep-last 1


def dds_type(msgtype: str) -> str:
    """``nav_msgs/msg/OccupancyGrid`` -> ``nav_msgs::msg::dds_::OccupancyGrid_`` (its CDR type name)."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@cache
def _jazzy() -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for f in sorted(convert.MSG_DIR.glob("*.msg")):
        store.register(get_types_from_msg(f.read_text(), f"roomhear_msgs/msg/{f.stem}"))
    return store


def type_hash(msgtype: str, distro: str) -> str:
    if distro not in DISTROS:
        raise ValueError(f"--distro: one of {', '.join(DISTROS)}, got {distro!r}")
    return "TypeHashNotSupported" if distro == "humble" else str(_jazzy().hash_rihs01(msgtype))


def ros_config(endpoint: str) -> Any:
    """A session on the ROS 2 side as rmw_zenoh's default session config makes one: a peer connected to
    the router, listening on loopback, timestamping on (a transient-local publisher's cache needs it)."""
    from roomhear_svc import transport

    conf = transport.config("peer", [endpoint], ["tcp/127.0.0.1:0"])
    conf.insert_json5("timestamping/enabled", "true")
    return conf


def mangle(name: str) -> str:
    return name.replace("/", "%") or "%"


class Ros2Bridge:
    """Publishes on ``ros_session`` (the ROS 2 machines' Zenoh network) what ``emit`` is given."""

    def __init__(self, ros_session: Any, domain: int = 0, distro: str = "jazzy", node: str = "roomhear",
                 namespace: str = "") -> None:  # fmt: skip
        import zenoh.ext

        if not 0 <= domain <= 232:
            raise ValueError(f"--domain: ROS_DOMAIN_ID must be in [0, 232], got {domain}")
        self.s = ros_session
        zid = str(ros_session.info.zid())
        ns = mangle(namespace)
        head = f"@ros2_lv/{domain}/{zid}/0"
        self._tokens = [ros_session.liveliness().declare_token(f"{head}/0/NN/%/{ns}/{node}")]
        self._pubs: dict[str, tuple[Any, bytes]] = {}
        self._seq = 0
        self._lock = threading.Lock()
        self.keys: dict[str, str] = {}
        for i, topic in enumerate(BRIDGED):
            msgtype = convert.TOPICS[topic]
            name = f"{namespace.strip('/')}/{topic.strip('/')}".strip("/")
            key = f"{domain}/{name}/{dds_type(msgtype)}/{type_hash(msgtype, distro)}"
            qos = LATCHED_QOS if topic in LATCHED else VOLATILE_QOS
            token = f"{head}/{10 + i}/MP/%/{ns}/{node}/{mangle('/' + name)}/{dds_type(msgtype)}/"
            token += f"{type_hash(msgtype, distro)}/{qos}"
            gid = hashlib.sha256(token.encode()).digest()[:16]
            if topic in LATCHED:
                pub = zenoh.ext.declare_advanced_publisher(
                    ros_session, key, cache=zenoh.ext.CacheConfig(1), publisher_detection=True
                )
            else:
                pub = ros_session.declare_publisher(key)
            self._pubs[topic] = (pub, gid)
            self._tokens.append(ros_session.liveliness().declare_token(token))
            self.keys[topic] = key

    def emit(self, topic: str, make: Callable[[int], Any]) -> None:
        ns = time.time_ns()
        pub, gid = self._pubs[topic]
        with self._lock:
            self._seq += 1
            seq = self._seq
        pub.put(convert.cdr(make(ns)), attachment=struct.pack("<qqB", seq, ns, len(gid)) + gid)

    def close(self) -> None:
        for pub, _ in self._pubs.values():
            pub.undeclare()
        for tok in self._tokens:
            tok.undeclare()
