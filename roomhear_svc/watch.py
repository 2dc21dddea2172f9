"""Keep a mission alive through driver deaths and emergency stops: pause, wait, repeat the cut command.

The planner watches the drivers' liveliness tokens (``roomhear/<robot>/alive/*``)
and the emergency stop (``roomhear/<robot>/estop``). A driver whose token goes
away (its process died, its link broke: the Zenoh lease is 1.5 s) has its
command in flight cancelled at once; the mission then pauses, with the map
kept, until the driver's token is back (``roomhear up`` or systemd restarts
it), and repeats the command. Only whole answers are used: a measurement cut
by a fault is measured again, never half-used. An emergency stop pauses the
mission the same way until ``roomhear/<robot>/rearm``.

A relative base move is not idempotent, so ``BaseProxy`` repeats what is left
of it: the target is fixed in the odometry frame before the first attempt.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh

from roomhear_svc.contracts import keys
from roomhear_svc.contracts.latch import Latch
from roomhear_svc.contracts.messages import Ack, Empty, Rearm, SafetyState
from roomhear_svc.contracts.status import MissionCancelled
from roomhear_svc.transport import NoReply, RemoteError, call_model

T = TypeVar("T")
DRIVERS = ("base", "arms", "audio")


class MissionAborted(RuntimeError):
    """The mission cannot go on: a driver stayed away longer than the pause limit, or the service closes."""


class DriverWatch:
    def __init__(
        self,
        session: Any,
        robot: str,
        drivers: tuple[str, ...] = DRIVERS,
        on_pause: Callable[[str], None] | None = None,
        on_resume: Callable[[], None] | None = None,
        pause_timeout_s: float = 600.0,
        estopped: bool = False,
        on_latch: Callable[[bool], None] | None = None,
    ) -> None:
        """``estopped``: the latch as it was left (a planner restarted while latched); ``on_latch`` is
        told every change of it, to keep it (the planner persists it)."""
        self.robot = robot
        self.on_latch = on_latch
        self.drivers = drivers
        self.on_pause, self.on_resume = on_pause, on_resume
        self.pause_timeout_s = pause_timeout_s
        self._cond = threading.Condition()
        self._alive: set[str] = set()
        self._inflight: dict[str, set[zenoh.CancellationToken]] = {d: set() for d in drivers}
        self.latch = Latch(keys.verb(robot, "planner", "safety"), estopped)
        self.closed = False
        self.cancelled = threading.Event()  # the mission's: set by a cancel, cleared when one starts
        self.events: list[tuple[float, str]] = []  # (monotonic time, what happened): for logs and tests
        self._live = session.liveliness().declare_subscriber(keys.alive(robot), self._on_alive, history=True)
        self._estop = session.declare_subscriber(keys.estop(robot), self._on_estop)

    # --- Zenoh callbacks: flags only -----------------------------------------------------
    def _on_alive(self, sample: zenoh.Sample) -> None:
        name = keys.service_of(str(sample.key_expr))
        cancel: list[zenoh.CancellationToken] = []
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(name)
                self.events.append((time.monotonic(), f"{name} up"))
            else:
                self._alive.discard(name)
                self.events.append((time.monotonic(), f"{name} lost"))
                cancel = list(self._inflight.get(name, ()))
            self._cond.notify_all()
        for tok in cancel:
            tok.cancel()

    def _on_estop(self, _sample: zenoh.Sample) -> None:
        with self._cond:
            self.latch.trip()
            self.events.append((time.monotonic(), "estop"))
            self._cond.notify_all()
        if self.on_latch:
            self.on_latch(True)

    # --- state ------------------------------------------------------------------------
    @property
    def estopped(self) -> bool:
        return self.latch.tripped.is_set()

    def rearmed(self, latch: int) -> RemoteError | None:
        """Release the robot's latch if ``latch`` is still the latest stop's number; else the refusal."""
        with self._cond:
            refused = self.latch.release(latch)
            if refused is not None:
                return refused
            self.events.append((time.monotonic(), "rearmed"))
            self._cond.notify_all()
        if self.on_latch:
            self.on_latch(False)
        return None

    def cancel(self) -> None:
        """End the mission now: its call in flight is cut and a pause it waits in ends
        (``MissionCancelled`` where it waits)."""
        with self._cond:
            self.cancelled.set()
            self.events.append((time.monotonic(), "cancelled"))
            tokens = [t for toks in self._inflight.values() for t in toks]
            self._cond.notify_all()
        for tok in tokens:
            tok.cancel()

    def alive(self) -> set[str]:
        with self._cond:
            return set(self._alive)

    def _blocker(self) -> str | None:
        if self.estopped:
            return "emergency stop (re-arm with roomhear/<robot>/rearm)".replace("<robot>", self.robot)
        lost = [d for d in self.drivers if d not in self._alive]
        return f"driver {', '.join(lost)} lost" if lost else None

    def wait_ready(self) -> None:
        """Return when every driver is up and no emergency stop is latched; pause (once) meanwhile."""
        with self._cond:
            why = self._blocker()
            if why is None:
                return
        if self.on_pause:
            self.on_pause(why)
        deadline = time.monotonic() + self.pause_timeout_s
        with self._cond:
            while (why := self._blocker()) is not None:
                if self.cancelled.is_set():
                    raise MissionCancelled("cancelled while paused")
                if self.closed:
                    raise MissionAborted("the planner service is closing")
                if time.monotonic() > deadline:
                    raise MissionAborted(f"{why} for more than {self.pause_timeout_s:.0f} s")
                self._cond.wait(0.2)
        if self.on_resume:
            self.on_resume()

    def call(self, driver: str, fn: Callable[[zenoh.CancellationToken], T]) -> T:
        """``fn(token)`` until it returns an answer of a driver that stayed alive through it."""
        while True:
            if self.cancelled.is_set():
                raise MissionCancelled("cancelled")
            if self.closed:
                raise MissionAborted("the planner service is closing")
            self.wait_ready()
            tok = zenoh.CancellationToken()
            with self._cond:
                self._inflight[driver].add(tok)
            try:
                return fn(tok)
            except NoReply:
                if self.cancelled.is_set():  # cut by the cancel, not by a lost driver
                    raise MissionCancelled("cancelled") from None
                if self.closed:
                    raise MissionAborted("the planner service is closing") from None
                # The router drops a dead driver's queryable and its token together, but the two
                # notices may arrive in either order: give the token a lease to go.
                with self._cond:
                    if not self._cond.wait_for(lambda: driver not in self._alive, timeout=2.0):
                        raise
            except RemoteError as exc:
                if exc.code != "estopped":
                    raise
                with self._cond:
                    self.latch.tripped.set()  # the driver saw the stop before we did (its sample will count it)
                if self.on_latch:
                    self.on_latch(True)
            finally:
                with self._cond:
                    self._inflight[driver].discard(tok)

    def close(self) -> None:
        """The service closes: the mission's call in flight is cut (it is repeated when the mission
        resumes), so that stopping the planner does not wait for a measurement to end."""
        with self._cond:
            self.closed = True
            tokens = [t for toks in self._inflight.values() for t in toks]
            self._cond.notify_all()
        for tok in tokens:
            tok.cancel()
        self._live.undeclare()
        self._estop.undeclare()


def rearm_latest(s: Any, safety_key: str, rearm_key: str, timeout_s: float) -> int:
    """Read a latch's number at ``safety_key`` and re-arm that one at ``rearm_key``; the number.

    What an operator means by "re-arm now": the stops seen so far, not one that comes while the
    re-arm waits (that one the service refuses, ``stale_rearm``)."""
    st = call_model(s, safety_key, Empty(), SafetyState, timeout_s)
    call_model(s, rearm_key, Rearm(latch=st.latch), Ack, timeout_s)
    return int(st.latch)
