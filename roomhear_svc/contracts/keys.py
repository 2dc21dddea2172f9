"""Zenoh key expressions, built and parsed in one place (docs/protocol.md lists them).

``roomhear/<robot>/<service>/<verb>`` for a service's queries and publications;
``roomhear/<robot>/alive/<service>`` for liveliness; the robot-wide keys
``estop``, ``rearm`` and ``map`` sit directly under the robot.
"""

from __future__ import annotations

PREFIX = "roomhear"


def verb(robot: str, service: str, name: str) -> str:
    """A service's query or publication key: ``roomhear/<robot>/<service>/<verb>``."""
    return f"{PREFIX}/{robot}/{service}/{name}"


def alive(robot: str, service: str = "*") -> str:
    """A service's liveliness token (``*``: every service's)."""
    return f"{PREFIX}/{robot}/alive/{service}"


def estop(robot: str) -> str:
    """The emergency stop: any publication on it halts every driver."""
    return f"{PREFIX}/{robot}/estop"


def rearm(robot: str) -> str:
    """The planner's re-arm command for the whole robot."""
    return f"{PREFIX}/{robot}/rearm"


def map_(robot: str) -> str:
    """The planner's map read."""
    return f"{PREFIX}/{robot}/map"


def every(robot: str, name: str) -> str:
    """The same verb of every service of a robot (a read: ``safety``, ``state``)."""
    return f"{PREFIX}/{robot}/*/{name}"


def service_of(key_expr: str) -> str:
    """The service a key belongs to: ``roomhear/rh1/arms/set`` -> ``arms``, ``.../alive/arms`` -> ``arms``."""
    parts = str(key_expr).split("/")
    if len(parts) < 3 or parts[0] != PREFIX:
        raise ValueError(f"key_expr: not a roomhear key: {key_expr!r}")
    return parts[-1] if parts[2] == "alive" else parts[2]
