"""``roomhear up``: the simulated world, the three drivers and the planner, as child processes.

A Zenoh router session in this process listens on the endpoint; every child
connects to it as a client. Ctrl-C or SIGTERM stops them all.

A child that exits is started again (only ``up`` may stop its children, so any
exit, even a clean one after a stray SIGTERM, is a fault; the systemd units use
``Restart=on-failure``, which leaves a clean exit alone): after 0.5 s, then
1, 2, 4, 8 s for each further death in a row (the back-off resets after a
minute of health); more than ``MAX_RESTARTS`` deaths within
``RESTART_WINDOW_S`` and ``up`` gives up, stops the rest and exits 1. The
simulated world is the exception: it *is* the room and the robot's place in
it, so a world that dies cannot come back as the same world, and ``up`` stops.
"""

from __future__ import annotations

import json
import logging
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
from roomhear_svc.transport import wait_alive

SERVICES = ("sim", "base", "arms", "audio", "planner")
BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0)
HEALTHY_S = 60.0
MAX_RESTARTS = 10
RESTART_WINDOW_S = 120.0


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class Supervisor:
    """Restart policy for one child: back-off in a row of deaths, a limit over a window."""

    def __init__(self) -> None:
        self.deaths: list[float] = []
        self.in_a_row = 0
        self.started = time.monotonic()

    def died(self, now: float) -> float | None:
        """Seconds to wait before the restart, or None: too many deaths, give up."""
        if now - self.started > HEALTHY_S:
            self.in_a_row = 0
        self.deaths = [t for t in self.deaths if now - t < RESTART_WINDOW_S] + [now]
        if len(self.deaths) > MAX_RESTARTS:
            return None
        delay = BACKOFF_S[min(self.in_a_row, len(BACKOFF_S) - 1)]
        self.in_a_row += 1
        return delay


def child_commands(
    rig_path: str, rig: RigConfig, endpoint: str, world: dict[str, Any] | None, audio: dict[str, Any], db: str | None
) -> dict[str, list[str]]:
    py = [sys.executable, "-m", "roomhear_svc.cli"]
    cmds: dict[str, list[str]] = {}
    if world is not None:
        z = rig.zenoh  # the world joins as the drivers do: a peer of theirs when they are peers
        zenoh_args = ["--mode", z.mode, *(a for e in z.listen for a in ("--listen", e))]
        cmds["sim"] = [
            *py,
            "world",
            "--robot",
            rig.robot,
            "--connect",
            endpoint,
            *zenoh_args,
            "--world",
            json.dumps(world),
        ]
    for kind in ("base", "arms", "audio"):
        extra = ["--options", json.dumps(audio)] if kind == "audio" and audio else []
        cmds[kind] = [*py, "driver", kind, "--rig", rig_path, "--connect", endpoint, *extra]
    cmds["planner"] = [*py, "planner", "--rig", rig_path, "--connect", endpoint, *(["--db", db] if db else [])]
    return cmds


_log = logging.getLogger("roomhear.up")


def log(msg: str) -> None:
    _log.warning("%s", msg)  # every line of the supervisor is news: a child died, restarted, or up gave up


def up(
    rig_path: str,
    rig: RigConfig,
    endpoint: str,
    world: dict[str, Any] | None,
    audio: dict[str, Any],
    db: str | None = None,
    ready: threading.Event | None = None,
    stop: threading.Event | None = None,
    announce: bool = True,
) -> int:
    """``announce``: print the endpoint once up and a line once stopped (the ``roomhear up`` command's
    output; a caller that gets the endpoint itself, as ``running``'s may, can leave them out)."""
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    procs: dict[str, subprocess.Popen[bytes]] = {}
    with transport.session(transport.config("router", listen=[endpoint])) as s:
        try:
            cmds = child_commands(rig_path, rig, endpoint, world, audio, db)
            for name, cmd in cmds.items():
                procs[name] = subprocess.Popen(cmd)
            missing = wait_alive(s, rig.robot, list(procs), 60.0)
            if missing:
                log(f"{', '.join(missing)} did not come up")
                return 1
            if announce:
                print(f"roomhear up: robot {rig.robot} listening on {endpoint} ({', '.join(procs)})", flush=True)
            if ready:
                ready.set()
            sup = {n: Supervisor() for n in procs}
            due: dict[str, float] = {}  # child -> when to start it again
            while not stop.wait(0.1):
                now = time.monotonic()
                for name, p in procs.items():
                    if name in due or p.poll() is None:
                        continue
                    how = describe_exit(p.returncode)
                    if name == "sim":
                        log(f"the simulated world {how}; it cannot be restarted as the same world: stopping")
                        return 1
                    delay = sup[name].died(now)
                    if delay is None:
                        log(f"{name} {how}; {MAX_RESTARTS} restarts within {RESTART_WINDOW_S:.0f} s: giving up")
                        return 1
                    log(f"{name} {how}; restarting it in {delay:.1f} s (restart {len(sup[name].deaths)})")
                    due[name] = now + delay
                for name, at in list(due.items()):
                    if now >= at:
                        procs[name] = subprocess.Popen(cmds[name])
                        sup[name].started = now
                        del due[name]
                        log(f"{name} restarted (pid {procs[name].pid})")
            return 0
        finally:
            # The planner first: its mission must be interrupted (and resume later), not fail on a
            # driver that went before it. The world last: a sim driver asks it for its state until it stops.
            order = (["planner"], [n for n in procs if n not in ("planner", "sim")], ["sim"])
            for group in ([procs[n] for n in names if n in procs] for names in order):
                for p in group:
                    if p.poll() is None:
                        p.send_signal(signal.SIGTERM)
                for p in group:
                    try:
                        p.wait(10)
                    except subprocess.TimeoutExpired:
                        p.kill()
                        p.wait()
            if announce:
                print("roomhear up: stopped", flush=True)


@contextmanager
def running(
    rig_path: str,
    world: dict[str, Any] | None,
    audio: dict[str, Any],
    db: str,
    endpoint: str | None = None,
    announce: bool = True,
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
        target=lambda: rc.append(up(rig_path, rig, endpoint, world, audio, db, ready, stop, announce)), daemon=True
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
