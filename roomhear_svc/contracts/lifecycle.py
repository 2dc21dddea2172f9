"""The lifecycle every backend shares, in the spirit of ros2_control's hardware components.

Building a backend touches nothing: ``configure`` opens the bus or device
(and checks what is on it), ``activate`` arms it (motors energised, ready to
play), ``deactivate`` disarms it, ``close`` releases the bus. ``halt`` is the
emergency stop, callable from any thread in any state; ``recover`` clears a
halt or a fault and arms again. A command in any state but ``active`` (or
``fault``, where a backend may still clear the fault itself, as a limit switch
is cleared by the next setpoint) is refused with ``NotActive`` before anything
moves.

::

    unconfigured --configure--> inactive --activate--> active
         ^                         ^  <--deactivate--   |  ^
         +--------close------------+                halt|  |recover
                                                        v  |
                                                estopped / fault
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from enum import StrEnum
from typing import Protocol, runtime_checkable


class LifecycleState(StrEnum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"
    ESTOPPED = "estopped"


COMMANDABLE = frozenset({LifecycleState.ACTIVE, LifecycleState.FAULT})


class NotActive(RuntimeError):
    """A command, or a transition, the backend's state does not allow."""


@runtime_checkable
class Lifecycle(Protocol):
    """``lifecycle`` is the state (``state`` is taken: the arms' reading of where they are)."""

    @property
    def lifecycle(self) -> LifecycleState: ...
    def configure(self) -> None: ...
    def activate(self) -> None: ...
    def halt(self) -> None: ...
    def recover(self) -> None: ...
    def deactivate(self) -> None: ...
    def close(self) -> None: ...


class LifecycleBackend:
    """The transitions, once: a backend overrides the ``on_*`` hooks it needs and guards its commands
    with ``require_active``. A hook that raises leaves the backend in ``fault`` (``configure``: unconfigured)."""

    _lifecycle: LifecycleState = LifecycleState.UNCONFIGURED
    _halts = 0  # a halt during a transition's hook outranks where the transition was going
    _lifecycle_lock: threading.Lock

    @property
    def lifecycle(self) -> LifecycleState:
        return self._lifecycle

    def _transition(self, verb: str, allowed: set[LifecycleState], hook: Callable[[], None], to: LifecycleState,
                    on_error: LifecycleState = LifecycleState.FAULT) -> None:  # fmt: skip
        if "_lifecycle_lock" not in self.__dict__:
            self._lifecycle_lock = threading.Lock()
        with self._lifecycle_lock:
            if self._lifecycle not in allowed:
                ok = ", ".join(sorted(allowed))
                raise NotActive(f"{verb}: the backend is {self._lifecycle}; {verb} needs one of: {ok}")
            halts = self._halts
            try:
                hook()
            except BaseException:
                self._lifecycle = on_error if self._halts == halts else LifecycleState.ESTOPPED
                raise
            halted = self._halts != halts and to != LifecycleState.UNCONFIGURED
            self._lifecycle = LifecycleState.ESTOPPED if halted else to

    def configure(self) -> None:
        S = LifecycleState
        self._transition("configure", {S.UNCONFIGURED}, self.on_configure, S.INACTIVE, S.UNCONFIGURED)

    def activate(self) -> None:
        self._transition("activate", {LifecycleState.INACTIVE}, self.on_activate, LifecycleState.ACTIVE)

    def deactivate(self) -> None:
        S = LifecycleState
        self._transition("deactivate", {S.ACTIVE, S.FAULT, S.ESTOPPED}, self.on_deactivate, S.INACTIVE)

    def recover(self) -> None:
        S = LifecycleState
        self._transition("recover", {S.ACTIVE, S.FAULT, S.ESTOPPED}, self.on_recover, S.ACTIVE)

    def halt(self) -> None:
        """Not behind the lifecycle lock: an emergency stop must never wait for a transition to end."""
        if self._lifecycle == LifecycleState.UNCONFIGURED:
            return  # nothing is open, nothing can move
        self._halts += 1
        try:
            self.on_halt()
        finally:
            self._lifecycle = LifecycleState.ESTOPPED

    def close(self) -> None:
        S = LifecycleState
        if self._lifecycle == S.UNCONFIGURED:
            return
        if self._lifecycle != S.INACTIVE:
            with contextlib.suppress(Exception):  # a backend that cannot disarm is still closed: the bus goes anyway
                self.deactivate()
        self._transition("close", set(S), self.on_close, S.UNCONFIGURED, S.UNCONFIGURED)

    def require_active(self, verb: str) -> None:
        if self._lifecycle not in COMMANDABLE:
            raise NotActive(f"{verb}: the backend is {self._lifecycle}; commands need it active (configure, activate)")

    def mark_fault(self) -> None:
        """A command met a hardware fault: ``recover`` (the driver's ``rearm``) clears it."""
        if self._lifecycle == LifecycleState.ACTIVE:
            self._lifecycle = LifecycleState.FAULT

    def mark_clear(self) -> None:
        """A command succeeded from ``fault``: the backend cleared the fault itself."""
        if self._lifecycle == LifecycleState.FAULT:
            self._lifecycle = LifecycleState.ACTIVE

    # the hooks: nothing to do unless a backend says otherwise
    def on_configure(self) -> None: ...
    def on_activate(self) -> None: ...
    def on_deactivate(self) -> None: ...
    def on_recover(self) -> None: ...
    def on_halt(self) -> None: ...
    def on_close(self) -> None: ...


def bring_up(backend: object) -> None:
    """Configure and activate a freshly built backend; on failure it is closed again."""
    assert isinstance(backend, Lifecycle), f"{type(backend).__name__} does not implement the lifecycle"
    backend.configure()
    try:
        backend.activate()
    except BaseException:
        backend.close()
        raise
