"""An emergency-stop latch whose stops are numbered, so that a re-arm releases only the stop it names.

Each driver holds one, and so does the planner (the robot's, persisted). A re-arm that names an
older stop than the latest is refused (``stale_rearm``): a re-arm that waited behind a long
measurement, or was typed before a second stop, can never release that second stop. The number and
the flag change together under one lock, so a stop that arrives while a re-arm checks is never lost.
"""

from __future__ import annotations

import threading

from roomhear_svc.transport import RemoteError


class Latch:
    def __init__(self, safety_key: str, latched: bool = False) -> None:
        """``safety_key``: where its number is read (named in a refusal); ``latched``: it starts held
        (kept from before a restart: stop number one)."""
        self.safety_key = safety_key
        self.tripped = threading.Event()
        self.seq = 0  # emergency stops seen
        self._lock = threading.Lock()
        if latched:
            self.trip()

    def trip(self) -> None:
        """A stop: cheap and non-blocking, safe on a Zenoh callback."""
        with self._lock:
            self.seq += 1
            self.tripped.set()

    def stale(self, latch: int) -> RemoteError | None:
        """The refusal of a re-arm naming ``latch`` if a later stop came (None: it is the latest)."""
        seq = self.seq
        if latch == seq:
            return None
        return RemoteError(
            "stale_rearm",
            f"this re-arm releases emergency stop {latch}, but the latest is {seq}: "
            f"read {self.safety_key} and re-arm that one",
            "latch",
        )

    def release(self, latch: int) -> RemoteError | None:
        """Clear the latch if ``latch`` is still the latest stop's number; else its refusal, latch kept."""
        with self._lock:
            refused = self.stale(latch)
            if refused is None:
                self.tripped.clear()
        return refused
