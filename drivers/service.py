"""A driver service: one backend behind its Zenoh keys, a liveliness token and a state publication.

``roomhear driver base|arms|audio --rig RIG.toml [--connect ENDPOINT]``. The
backend is whatever the rig file names; the service takes it through its
lifecycle (``contracts.lifecycle``: configured and activated before anything
is served, deactivated and closed on exit), moves messages and keeps the
rules no backend may skip:

- Emergency stop: any sample on ``roomhear/<robot>/estop`` halts the backend
  (``halt()``, from a thread of its own, so a command in progress cannot delay
  it) and latches; motion verbs then answer ``estopped`` until a
  ``roomhear/<robot>/<kind>/rearm`` query for exactly that key (``recover()``). Whether a
  command was cut by the stop or refused after it, it reports ``estopped``,
  never success. The latch outlives this process: a driver that starts asks
  every service's ``safety`` (the planner persists the robot's latch) and comes
  up latched if any holds it.
- Commands (every verb but the reads in ``READS``) act only on an exact-key
  query with a JSON object (``transport.command_refusal``).
- Recordings: a measurement whose recording is clipped, silent or hit by an
  xrun is repeated up to the rig's ``max_attempts``, then reported. Each
  measurement's RIRs are also published on ``audio/rirs`` (the reply's JSON as
  the attachment, the samples as the payload), so a recorder or a viewer hears
  them without asking.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from drivers.audio.quality import RecordingFault
from drivers.world.client import WorldClient
from roomhear_svc import registry, transport
from roomhear_svc.contracts import keys
from roomhear_svc.contracts.latch import Latch
from roomhear_svc.contracts.lifecycle import Lifecycle
from roomhear_svc.contracts.messages import (
    Ack,
    ArmsSet,
    BaseMove,
    Empty,
    MeasurementWire,
    MeasureRequest,
    OdometryFrame,
    Rearm,
    SafetyState,
)
from roomhear_svc.contracts.rig import RigConfig, load_rig

KINDS = ("base", "arms", "audio")
READS = {"pose", "get", "frame", "safety"}  # every other verb is a command: exact key, JSON object only


class Safety:
    """The emergency-stop latch of one driver: tripped by any estop sample, cleared only by ``rearm``."""

    def __init__(
        self, kind: str, robot: str, backend: Lifecycle, publish: Callable[[bytes], None] | None = None
    ) -> None:
        self.kind, self.robot, self.backend = kind, robot, backend
        self.publish = publish
        self.latch_state = Latch(keys.verb(robot, kind, "safety"))
        self.unknown = False  # latched only for want of an answer (``learn_latch``): nobody's stop
        self.tripped = self.latch_state.tripped
        self._wake = threading.Event()
        self._closed = False
        self.last_halt_s: float | None = None
        self._seen = 0.0
        self._thread = threading.Thread(target=self._halter, name=f"{kind}/estop", daemon=True)
        self._thread.start()

    def on_estop(self, _sample: Any = None) -> None:
        """Zenoh callback: only sets flags, the halting happens on the halter thread."""
        self._seen = time.monotonic()
        self.latch_state.trip()
        self._wake.set()

    def _halter(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._closed:
                return
            seen = self._seen
            try:
                self.backend.halt()
                self.last_halt_s = time.monotonic() - seen
                detail = ""
            except Exception as exc:  # a backend that cannot halt is the worst news: say it loudly
                detail = f"halt failed: {type(exc).__name__}: {exc}"
                logging.getLogger(f"roomhear.driver.{self.kind}").error("estop: %s", detail)
            self._announce(detail)

    def _safety_state(self, detail: str = "") -> SafetyState:
        return SafetyState(
            estopped=self.tripped.is_set(),
            halt_s=self.last_halt_s,
            detail=detail,
            backend=self.backend.lifecycle,
            latch=self.latch_state.seq,
            unknown=self.unknown,
        )

    def _announce(self, detail: str = "") -> None:
        if self.publish is not None:
            self.publish(self._safety_state(detail).model_dump_json().encode())

    def latch(self, detail: str, unknown: bool = False) -> None:
        """Come up latched: the robot's stop was latched when this driver (re)started, or (``unknown``)
        nobody could say whether it was, and it fails closed."""
        logging.getLogger(f"roomhear.driver.{self.kind}").warning("starting latched: %s", detail)
        self.unknown = unknown
        self.on_estop()

    def state(self, p: bytes) -> bytes:
        """The ``safety`` read: whether this driver holds the latch."""
        if p:
            Empty.model_validate_json(p)
        return self._safety_state().model_dump_json().encode()

    def check(self) -> None:
        if self.tripped.is_set():
            raise transport.RemoteError(
                "estopped", f"emergency stop is latched; re-arm with roomhear/{self.robot}/{self.kind}/rearm"
            )

    def rearm(self, lock: threading.Lock) -> Callable[[bytes], bytes]:
        """The ``rearm`` verb (``Rearm``): the backend's ``recover`` (faults cleared, armed again), then the
        latch, after the command in hand ends, and only if no emergency stop came after the one it names.

        The number is checked again, with the latch held still, after ``recover``: a stop that arrived
        while this waited for the lock (a long measurement) or while the backend recovered is never
        released, and the backend that ``recover`` armed is halted again."""

        def run(p: bytes) -> bytes:
            req = Rearm.model_validate_json(p)
            if (refused := self.latch_state.stale(req.latch)) is not None:
                raise refused
            if not lock.acquire(timeout=30.0):
                raise transport.RemoteError("busy", "a command is still running; try again")
            try:
                self.release(req.latch)
            finally:
                lock.release()
            return Ack().model_dump_json().encode()

        return run

    def release(self, latch: int) -> None:
        """Recover the backend and clear the latch if stop ``latch`` is still the latest (the caller holds
        the driver's lock); ``stale_rearm`` if not, the backend halted again."""
        if (refused := self.latch_state.stale(latch)) is not None:
            raise refused
        self.backend.recover()
        if (refused := self.latch_state.release(latch)) is not None:
            self.backend.halt()  # recover armed it; the later stop stands
            raise refused
        self.unknown = False
        self._announce()

    def close(self) -> None:
        self._closed = True
        self._wake.set()
        self._thread.join(2.0)


LEASE_S = 120.0  # a lease unused this long is free: a mission measures every few seconds, or is paused


class Lease:
    """The audio device's holder: a mission's sweeps are not interleaved with anyone else's.

    A measurement naming a lease takes it (a planner restarted with a new one takes over); one
    that names another lease, or none, while the lease was used within ``LEASE_S`` is answered
    ``busy``. In the simulator a foreign sweep would also shift the noise of the mission's next
    ones; on a rig it would sound in the middle of its recordings."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.holder: str | None = None
        self.used = -math.inf
        self.clock = clock

    def take(self, lease: str | None) -> None:
        now = self.clock()
        if lease is not None:
            self.holder, self.used = lease, now
        elif self.holder is not None and now - self.used < LEASE_S:
            raise transport.RemoteError(
                "busy", f"a mission is measuring (lease {self.holder}); try again when it ends", "lease"
            )


def handlers(
    kind: str,
    backend: Any,
    lock: threading.Lock,
    safety: Safety | None = None,
    max_attempts: int = 1,
    publish_rirs: Callable[[bytes, bytes], None] | None = None,
) -> dict[str, Callable[[bytes], bytes | transport.Answer]]:
    """The verbs of one driver. Every request is validated before the backend sees it.
    ``publish_rirs(head, samples)``: the audio driver's publication of every measurement."""
    lease = Lease()

    def locked(f: Callable[[bytes], Any], moves: bool = False) -> Callable[[bytes], bytes | transport.Answer]:
        def run(p: bytes) -> bytes | transport.Answer:
            with lock:
                if moves and safety is not None:
                    safety.check()
                    try:
                        out = f(p)
                    except Exception:
                        safety.check()  # cut by an emergency stop: say that, not what it broke
                        raise
                    safety.check()
                else:
                    out = f(p)
            return out if isinstance(out, transport.Answer) else out.model_dump_json().encode()

        return run

    def measure(p: bytes) -> transport.Answer:
        req = MeasureRequest.model_validate_json(p)
        lease.take(req.lease)
        for attempt in range(1, max_attempts + 1):
            try:
                ans = transport.Answer(*MeasurementWire.encode(backend.measure(req)))
            except RecordingFault as exc:
                logging.getLogger("roomhear.driver.audio").warning("attempt %d/%d: %s", attempt, max_attempts, exc)
                last = exc
                continue
            if publish_rirs is not None and ans.data is not None:
                publish_rirs(ans.payload, ans.data)
            return ans
        raise transport.RemoteError("recording_fault", f"{last} ({max_attempts} attempts)", "recording")

    def empty(p: bytes) -> None:
        if p:
            Empty.model_validate_json(p)

    def read(get: Callable[[], Any]) -> Callable[[bytes], Any]:
        """A read: its payload must be empty (or ``{}``), then ``get``'s answer."""

        def handler(p: bytes) -> Any:
            empty(p)
            return get()

        return handler

    def stop(p: bytes) -> Ack:
        empty(p)
        backend.stop()
        return Ack()

    if kind == "base":
        return {
            "move": locked(lambda p: backend.move(BaseMove.model_validate_json(p)), moves=True),
            "pose": locked(read(backend.pose)),
            "frame": locked(read(lambda: OdometryFrame(frame_id=backend.odometry_frame()))),
            "stop": locked(stop),
        }
    if kind == "arms":
        return {
            "set": locked(lambda p: backend.set(ArmsSet.model_validate_json(p)), moves=True),
            "get": locked(read(backend.state)),
            "stop": locked(stop),
        }
    if kind == "audio":
        return {"measure": locked(measure, moves=True)}
    raise ValueError(f"kind: must be one of {KINDS}, got {kind!r}")


def state_of(kind: str, backend: Any) -> bytes | None:
    if kind == "base":
        return backend.pose().model_dump_json().encode()
    if kind == "arms":
        return backend.state().model_dump_json().encode()
    return None


WORLD_WAIT_S = 30.0
LATCH_ASK_S = 2.0
LATCH_RETRY_S = 0.2  # how often a driver that could not learn the latch asks again


def latch_holder(s: Any, robot: str, kind: str, timeout_s: float = LATCH_ASK_S) -> tuple[str | None, bool]:
    """Who holds ``robot``'s emergency-stop latch, asked on exact keys (an ACL answers no wildcard):
    the planner's ``safety`` (it keeps the robot's latch) and the other drivers'. ``(holder, known)``:
    a holder if any says estopped; known (False: nobody can say) only once the planner has answered."""
    holder, known = None, False
    for other in ("planner", *(k for k in KINDS if k != kind)):
        try:
            st = transport.call_model(s, keys.verb(robot, other, "safety"), Empty(), SafetyState, timeout_s)
        except (transport.NoReply, transport.RemoteError, ValueError):
            continue
        if st.estopped and not st.unknown:  # a driver latched for want of an answer holds no stop
            return other, True
        known = known or other == "planner"
    return holder, known


def learn_latch(s: Any, robot: str, kind: str, safety: Safety, lock: threading.Lock, stop: threading.Event) -> None:
    """Fail closed: a driver that could not learn the robot's latch at start came up latched; ask the
    planner every ``LATCH_RETRY_S`` until it answers, then hold the latch (its holder's) or release the
    one it came up with. A stop that came meanwhile is kept (``Safety.release`` refuses a later number)."""
    unknown = safety.latch_state.seq
    while not stop.wait(LATCH_RETRY_S):
        holder, known = latch_holder(s, robot, kind)
        if holder is not None:
            logging.getLogger(f"roomhear.driver.{kind}").warning("%s holds the emergency-stop latch", holder)
            safety.unknown = False  # latched now for the robot's stop
            return
        if known:
            logging.getLogger(f"roomhear.driver.{kind}").info("the robot's latch is not held: arming")
            with lock, contextlib.suppress(transport.RemoteError):  # a stop came meanwhile: it stands
                safety.release(unknown)
            return


def run(kind: str, rig: RigConfig, connect: list[str] | None, stop: threading.Event, options: dict[str, Any]) -> None:
    section = getattr(rig, kind)
    z = rig.zenoh
    cfg = transport.config(
        z.mode, connect or z.connect, z.listen, z.config_file, wait=True, tls=transport.Tls.of(z.tls_dir, kind)
    )
    with transport.session(cfg) as s:
        world = WorldClient(s, rig.robot)
        if section.backend == "sim" and transport.wait_alive(s, rig.robot, ["sim"], WORLD_WAIT_S):
            # ``up`` starts the world beside the drivers: a sim backend asks it for state at once
            logging.getLogger(f"roomhear.driver.{kind}").warning("no simulated world after %s s", WORLD_WAIT_S)
        backend = registry.create(kind, section.backend, {**section.options, **options}, world)
        backend.configure()  # a bus or device that cannot be opened ends the driver here, before it serves
        lock = threading.Lock()
        svc = transport.Service(s, rig.robot, kind)
        safety_pub = svc.publisher("safety")
        safety = Safety(kind, rig.robot, backend, safety_pub.put)
        estop_sub = s.declare_subscriber(keys.estop(rig.robot), safety.on_estop)
        # before arming or serving anything: no command runs unlatched
        holder, known = latch_holder(s, rig.robot, kind)
        if holder is not None:
            safety.latch(f"{holder} holds the emergency-stop latch")  # halted unarmed; rearm arms it
        elif not known:
            why = f"the robot's latch is not known yet: no answer from {keys.verb(rig.robot, 'planner', 'safety')}"
            safety.latch(why, unknown=True)
        else:
            with lock:
                if not safety.tripped.is_set():
                    backend.activate()
        rirs_pub = svc.publisher("rirs") if kind == "audio" else None
        publish = (lambda head, data: rirs_pub.put(data, attachment=head)) if rirs_pub is not None else None
        for verb, h in handlers(kind, backend, lock, safety, section.max_attempts, publish).items():
            svc.serve(verb, h, command=verb not in READS)
        svc.serve("rearm", safety.rearm(lock), command=True)
        svc.serve("safety", safety.state)
        if holder is None and not known:
            learn_latch(s, rig.robot, kind, safety, lock, stop)  # serving reads and rearm meanwhile
        svc.alive()  # the planner commands a driver it sees alive: only once the latch is known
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
                logging.getLogger(f"roomhear.driver.{kind}").warning("state: %s", exc)
        estop_sub.undeclare()
        svc.close()
        safety.close()
        backend.close()  # deactivate (motors idle), then the bus


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="roomhear driver")
    ap.add_argument("kind", choices=KINDS, help="which driver")
    ap.add_argument("--rig", required=True, help="the rig file: backends, CAN, audio (deploy/rigs/, docs/hardware.md)")
    ap.add_argument("--connect", action="append", help="Zenoh endpoint (overrides the rig file)")
    ap.add_argument("--options", default="{}", help="JSON merged over the rig file's backend options")
    ap.add_argument("--can-log", help="log every CAN frame to this file (.log or .asc)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    rig = load_rig(args.rig)
    opts = json.loads(args.options)
    if args.can_log:
        opts["can_log"] = args.can_log
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    run(args.kind, rig, args.connect, stop, opts)
    return 0
