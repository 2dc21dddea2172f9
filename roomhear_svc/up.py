"""``roomhear up``: the simulated world, the three drivers and the planner, as child processes.

A Zenoh router session in this process listens on the endpoint; every child
connects to it as a client. Ctrl-C or SIGTERM stops them all.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from roomhear_svc import transport
from roomhear_svc.contracts.rig import RigConfig, load_rig

SERVICES = ("sim", "base", "arms", "audio", "planner")


def child_commands(
    rig_path: str, rig: RigConfig, endpoint: str, world: dict[str, Any] | None, audio: dict[str, Any], db: str | None
) -> dict[str, list[str]]:
    py = [sys.executable, "-m", "roomhear_svc.cli"]
    cmds: dict[str, list[str]] = {}
    if world is not None:
        cmds["sim"] = [*py, "world", "--robot", rig.robot, "--connect", endpoint, "--world", json.dumps(world)]
    for kind in ("base", "arms", "audio"):
        extra = ["--options", json.dumps(audio)] if kind == "audio" and audio else []
        cmds[kind] = [*py, "driver", kind, "--rig", rig_path, "--connect", endpoint, *extra]
    cmds["planner"] = [*py, "planner", "--rig", rig_path, "--connect", endpoint, *(["--db", db] if db else [])]
    return cmds


def wait_alive(s: Any, robot: str, names: list[str], timeout_s: float) -> list[str]:
    """Names still without a liveliness token when ``timeout_s`` runs out (empty: all up)."""
    deadline = time.monotonic() + timeout_s
    missing = list(names)
    while missing and time.monotonic() < deadline:
        seen = {
            str(r.ok.key_expr).rsplit("/", 1)[-1]
            for r in s.liveliness().get(f"roomhear/{robot}/alive/*", timeout=1.0)
            if r.ok
        }
        missing = [n for n in names if n not in seen]
        if missing:
            time.sleep(0.1)
    return missing


def up(
    rig_path: str,
    rig: RigConfig,
    endpoint: str,
    world: dict[str, Any] | None,
    audio: dict[str, Any],
    db: str | None = None,
    ready: threading.Event | None = None,
    stop: threading.Event | None = None,
) -> int:
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    procs: dict[str, subprocess.Popen[bytes]] = {}
    with transport.session(transport.config("router", listen=[endpoint])) as s:
        try:
            for name, cmd in child_commands(rig_path, rig, endpoint, world, audio, db).items():
                procs[name] = subprocess.Popen(cmd)
            missing = wait_alive(s, rig.robot, list(procs), 60.0)
            if missing:
                print(f"roomhear up: {', '.join(missing)} did not come up", file=sys.stderr, flush=True)
                return 1
            print(f"roomhear up: robot {rig.robot} listening on {endpoint} ({', '.join(procs)})", flush=True)
            if ready:
                ready.set()
            while not stop.wait(0.5):
                dead = [n for n, p in procs.items() if p.poll() is not None]
                if dead:
                    print(f"roomhear up: {', '.join(dead)} exited", file=sys.stderr, flush=True)
                    return 1
            return 0
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            for p in procs.values():
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            print("roomhear up: stopped", flush=True)


@contextmanager
def running(
    rig_path: str, world: dict[str, Any] | None, audio: dict[str, Any], db: str, endpoint: str | None = None
) -> Iterator[str]:
    """`up` in a background thread: yields the endpoint once every service is alive, stops them all after."""
    if endpoint is None:
        with socket.socket() as sk:
            sk.bind(("127.0.0.1", 0))
            endpoint = f"tcp/127.0.0.1:{sk.getsockname()[1]}"
    ready, stop = threading.Event(), threading.Event()
    rc: list[int] = []
    rig = load_rig(rig_path)
    t = threading.Thread(
        target=lambda: rc.append(up(rig_path, rig, endpoint, world, audio, db, ready, stop)), daemon=True
    )
    t.start()
    try:
        while not ready.wait(0.2):
            if not t.is_alive():
                raise RuntimeError(f"the services did not start (exit {rc})")
        yield endpoint
    finally:
        stop.set()
        t.join(30)


def default_rig() -> str:
    return str(Path(__file__).resolve().parent.parent / "deploy" / "rigs" / "sim.toml")
