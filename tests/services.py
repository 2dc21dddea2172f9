"""Helpers to run the services on loopback for tests: a free port, `roomhear up` in a thread."""

from __future__ import annotations

import socket
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

from roomhear_svc.up import running

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def services(
    world: dict[str, Any], audio: dict[str, Any], rig: str = "deploy/rigs/sim.toml", db: str | None = None
) -> AbstractContextManager[str]:
    """`roomhear up` on a free loopback port; yields the endpoint; stops everything on exit."""
    return running(str(ROOT / rig), world, audio, db or ":memory:")
