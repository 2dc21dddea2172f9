"""Helpers to run the services on loopback for tests: a free port, `roomhear up` in a thread."""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from roomhear_svc.contracts.rig import load_rig
from roomhear_svc.up import up

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def services(
    world: dict[str, Any], audio: dict[str, Any], rig: str = "deploy/rigs/sim.toml", db: str | None = None
) -> Iterator[str]:
    """`roomhear up` on a free loopback port; yields the endpoint; stops everything on exit."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rig_path = str(ROOT / rig)
    ready, stop = threading.Event(), threading.Event()
    rc: list[int] = []
    t = threading.Thread(
        target=lambda: rc.append(up(rig_path, load_rig(rig_path), endpoint, world, audio, db, ready, stop)), daemon=True
    )
    t.start()
    try:
        while not ready.wait(0.2):
            if not t.is_alive():
                raise RuntimeError(f"roomhear up exited with {rc}")
        yield endpoint
    finally:
        stop.set()
        t.join(30)
