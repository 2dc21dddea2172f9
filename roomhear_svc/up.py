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

A rig with ``[sim_audio]`` (deploy/rigs/sim-audio.toml) has a real audio backend
on a simulated sound card: the world starts first, with a private audio server
in a folder of its own and the room in the loop, and every child reaches that
server (``audio_env``); the folder goes when ``up`` stops.

The children die with ``up``: each runs in its own process group (a Ctrl-C in the terminal reaches
``up`` alone, which stops them in order) with a parent-death signal (``up`` killed, even by
SIGKILL, and the kernel sends every child SIGTERM). ``up`` holds the map database's lock
(``statelock``): a second instance on the same state folder refuses to start.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from roomhear_svc import transport
from roomhear_svc.contracts.rig import RigConfig, RigError, load_rig, planner_db
from roomhear_svc.measurement.sweep import SweepConfig
from roomhear_svc.statelock import StateLock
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


def audio_env(folder: str | Path) -> dict[str, str]:
    """How a process reaches the private audio server in ``folder`` (the layout of sim.audio_server's:
    its socket, its client configuration with autospawn off, its cookie)."""
    f = Path(folder)
    return {
        "PULSE_SERVER": f"unix:{f / 'native'}",
        "PULSE_CLIENTCONFIG": str(f / "client.conf"),
        "PULSE_COOKIE": str(f / "cookie"),
    }


def sim_audio_plan(
    rig: RigConfig, world: dict[str, Any] | None, audio: dict[str, Any], folder: str
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The world, the audio driver's options and the sound card of a rig with ``[sim_audio]``.

    The card runs at the world's rate: ``--fs`` if given (it then sets the sweep's), else the
    rig's sweep's. The world's noise (``--snr``) is the room's to add, not the driver's.
    """
    sec = rig.sim_audio
    if sec is None or world is None:
        raise RigError("sim_audio: a simulated sound card needs the simulated world")
    rig_sweep = dict(rig.audio.options.get("sweep") or {})
    sweep = SweepConfig(**{**rig_sweep, "fs_hz": world.get("fs_hz", SweepConfig(**rig_sweep).fs_hz)})
    card = {
        "folder": folder,
        "block_frames": sec.block_frames,
        "rir_length_s": sec.rir_length_s,
        "snr_db": audio.get("snr_db"),
        "sweep_amplitude": sweep.amplitude,
    }
    return {**world, "fs_hz": sweep.fs_hz}, {"sweep": sweep.model_dump()}, card


def child_commands(
    rig_path: str,
    rig: RigConfig,
    endpoint: str,
    world: dict[str, Any] | None,
    audio: dict[str, Any],
    db: str | None,
    card: dict[str, Any] | None = None,
) -> dict[str, list[str]]:
    py = [sys.executable, "-m", "roomhear_svc.cli"]
    cmds: dict[str, list[str]] = {}
    if world is not None:
        z = rig.zenoh  # the world joins as the drivers do: a peer of theirs when they are peers
        zenoh_args = ["--mode", z.mode, *(a for e in z.listen for a in ("--listen", e))]
        zenoh_args += ["--tls-dir", z.tls_dir] if z.tls_dir else []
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
            *(["--audio-card", json.dumps(card)] if card else []),
        ]
    for kind in ("base", "arms", "audio"):
        extra = ["--options", json.dumps(audio)] if kind == "audio" and audio else []
        cmds[kind] = [*py, "driver", kind, "--rig", rig_path, "--connect", endpoint, *extra]
    cmds["planner"] = [*py, "planner", "--rig", rig_path, "--connect", endpoint, *(["--db", db] if db else [])]
    return cmds


_log = logging.getLogger("roomhear.up")
PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _die_with_parent(parent: int) -> Callable[[], None]:
    """A child's first act (``preexec_fn``): SIGTERM when the thread that started it dies; exit at
    once if that happened already (the parent died between fork and here)."""
    import ctypes

    try:
        libc: Any = ctypes.CDLL(None, use_errno=True)
    except OSError:
        libc = None

    def setup() -> None:
        if libc is not None and sys.platform.startswith("linux"):
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:
            os._exit(1)

    return setup


def spawn(cmd: list[str], env: Any) -> subprocess.Popen[bytes]:
    """A child service: in a process group of its own, dying with ``up``."""
    return subprocess.Popen(cmd, env=env, process_group=0, preexec_fn=_die_with_parent(os.getpid()))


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
    db = planner_db(rig, db)
    with StateLock(db, endpoint):  # before anything starts: a second instance changes nothing
        return _up(rig_path, rig, endpoint, world, audio, db, ready, stop, announce)


def _up(
    rig_path: str,
    rig: RigConfig,
    endpoint: str,
    world: dict[str, Any] | None,
    audio: dict[str, Any],
    db: str,
    ready: threading.Event | None,
    stop: threading.Event,
    announce: bool,
) -> int:
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    procs: dict[str, subprocess.Popen[bytes]] = {}
    folder, env, card = None, None, None
    if rig.sim_audio is not None:
        folder = tempfile.mkdtemp(prefix="roomhear-audio-")
        world, audio, card = sim_audio_plan(rig, world, audio, folder)
        env = {**os.environ, **audio_env(folder)}
    # A rig with a router_config (TLS and the ACL) has it for up's router too; the endpoint is up's.
    with transport.session(transport.config("router", listen=[endpoint], extra=rig.zenoh.router_config)) as s:
        try:
            cmds = child_commands(rig_path, rig, endpoint, world, audio, db, card)
            # A sound card the audio driver opens must be there first: the world brings it.
            for wave in (["sim"], [n for n in cmds if n != "sim"]) if card else (list(cmds),):
                for name in wave:
                    procs[name] = spawn(cmds[name], env)
                missing = wait_up(s, rig.robot, {n: procs[n] for n in wave}, 60.0)
                if missing:
                    dead = [f"{n} {describe_exit(procs[n].returncode)}" for n in missing if procs[n].poll() is not None]
                    log(f"{', '.join(missing)} did not come up" + (f" ({'; '.join(dead)})" if dead else ""))
                    return 1
            if announce:
                print(f"roomhear up: robot {rig.robot} listening on {endpoint} ({', '.join(procs)})", flush=True)
            if ready:
                ready.set()
            return supervise(procs, cmds, stop, env)
        finally:
            stop_all(procs)
            if folder is not None:
                shutil.rmtree(folder, ignore_errors=True)
            if announce:
                print("roomhear up: stopped", flush=True)


def wait_up(s: Any, robot: str, procs: dict[str, subprocess.Popen[bytes]], timeout_s: float) -> list[str]:
    """The children still not alive after ``timeout_s``; sooner when one of them has exited already."""
    deadline = time.monotonic() + timeout_s
    while True:
        missing = wait_alive(s, robot, list(procs), min(1.0, max(0.0, deadline - time.monotonic())))
        if not missing or time.monotonic() >= deadline or any(procs[n].poll() is not None for n in missing):
            return missing


def supervise(
    procs: dict[str, subprocess.Popen[bytes]], cmds: dict[str, list[str]], stop: threading.Event, env: Any
) -> int:
    """Restart children that die (with back-off), until ``stop``; 1 when the world dies or restarts run out."""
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
                procs[name] = spawn(cmds[name], env)
                sup[name].started = now
                del due[name]
                log(f"{name} restarted (pid {procs[name].pid})")
    return 0


def stop_all(procs: dict[str, subprocess.Popen[bytes]]) -> None:
    """The planner first: its mission must be interrupted (and resume later), not fail on a driver
    that went before it. The world last: a sim driver asks it for its state until it stops."""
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
