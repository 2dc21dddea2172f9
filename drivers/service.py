"""A driver service: one backend behind its Zenoh keys, a liveliness token and a state publication.

``roomhear driver base|arms|audio --rig RIG.toml [--connect ENDPOINT]``. The
backend is whatever the rig file names; the service only moves messages.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

from drivers.world.client import WorldClient
from roomhear_svc import registry, transport
from roomhear_svc.contracts.messages import (
    Ack,
    ArmsSet,
    BaseMove,
    Empty,
    MeasurementWire,
    MeasureRequest,
)
from roomhear_svc.contracts.rig import RigConfig, load_rig

KINDS = ("base", "arms", "audio")


def handlers(kind: str, backend: Any, lock: threading.Lock) -> dict[str, Callable[[bytes], bytes | transport.Answer]]:
    """The verbs of one driver. Every request is validated before the backend sees it."""

    def locked(f: Callable[[bytes], Any]) -> Callable[[bytes], bytes | transport.Answer]:
        def run(p: bytes) -> bytes | transport.Answer:
            with lock:
                out = f(p)
            return out if isinstance(out, transport.Answer) else out.model_dump_json().encode()

        return run

    def measure(p: bytes) -> transport.Answer:
        return transport.Answer(*MeasurementWire.encode(backend.measure(MeasureRequest.model_validate_json(p))))

    def empty(p: bytes) -> None:
        if p:
            Empty.model_validate_json(p)

    def stop(p: bytes) -> Ack:
        empty(p)
        backend.stop()
        return Ack()

    if kind == "base":
        return {
            "move": locked(lambda p: backend.move(BaseMove.model_validate_json(p))),
            "pose": locked(lambda p: (empty(p), backend.pose())[1]),
            "stop": locked(stop),
        }
    if kind == "arms":
        return {
            "set": locked(lambda p: backend.set(ArmsSet.model_validate_json(p))),
            "get": locked(lambda p: (empty(p), backend.state())[1]),
            "stop": locked(stop),
        }
    if kind == "audio":
        return {"measure": locked(measure)}
    raise ValueError(f"kind: must be one of {KINDS}, got {kind!r}")


def state_of(kind: str, backend: Any) -> bytes | None:
    if kind == "base":
        return backend.pose().model_dump_json().encode()
    if kind == "arms":
        return backend.state().model_dump_json().encode()
    return None


def run(kind: str, rig: RigConfig, connect: list[str] | None, stop: threading.Event, options: dict[str, Any]) -> None:
    section = getattr(rig, kind)
    cfg = transport.config(rig.zenoh.mode, connect or rig.zenoh.connect, rig.zenoh.listen, rig.zenoh.config_file)
    with transport.session(cfg) as s:
        world = WorldClient(s, rig.robot)
        backend = registry.create(kind, section.backend, {**section.options, **options}, world)
        lock = threading.Lock()
        svc = transport.Service(s, rig.robot, kind)
        for verb, h in handlers(kind, backend, lock).items():
            svc.serve(verb, h)
        svc.alive()
        pub = svc.publisher("state") if kind != "audio" else None
        period = 1.0 / section.state_rate_hz
        while not stop.wait(period):
            if pub is None:
                continue
            try:
                with lock:
                    st = state_of(kind, backend)
                if st is not None:
                    pub.put(st)
            except Exception as exc:  # a backend that cannot report its state is reported, not fatal
                print(f"roomhear driver {kind}: state: {exc}", file=sys.stderr, flush=True)
        svc.close()
        close = getattr(backend, "close", None)
        if close:
            close()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="roomhear driver")
    ap.add_argument("kind", choices=KINDS)
    ap.add_argument("--rig", required=True)
    ap.add_argument("--connect", action="append", help="Zenoh endpoint (overrides the rig file)")
    ap.add_argument("--options", default="{}", help="JSON merged over the rig file's backend options")
    ap.add_argument("--can-log", help="log every CAN frame to this file (.log or .asc)")
    args = ap.parse_args(argv)
    rig = load_rig(args.rig)
    opts = json.loads(args.options)
    if args.can_log:
        opts["can_log"] = args.can_log
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    run(args.kind, rig, args.connect, stop, opts)
    return 0
