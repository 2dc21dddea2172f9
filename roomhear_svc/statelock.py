"""One instance per map database: a lock beside it, naming who holds it.

Two ``roomhear up`` (or two planners) on one state folder would run missions into one database,
each resuming the other's "unfinished" mission: the second refuses, with the holder's pid and
endpoint. The lock is ``flock`` on ``<db>.lock``: the kernel drops it when its holder dies, so a
killed instance never leaves a stale lock behind. A planner started by ``up`` runs under up's lock
(the lock file names up's pid, which is the planner's parent).
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path
from typing import IO, Any


class StateLocked(RuntimeError):
    pass


def lock_path(db: str) -> Path:
    return Path(f"{db}.lock")


def holder(db: str) -> dict[str, Any]:
    """What the lock file says of its holder (``pid``, ``endpoint``); {} if it says nothing readable."""
    try:
        out: dict[str, Any] = json.loads(lock_path(db).read_text())
    except (OSError, ValueError):
        return {}
    return out if isinstance(out, dict) else {}


class StateLock:
    """Held from ``acquire`` to ``close`` (or the holder's death)."""

    def __init__(self, db: str, endpoint: str | None) -> None:
        self.db, self.endpoint = db, endpoint
        self._f: IO[str] | None = None

    def acquire(self) -> StateLock:
        if self.db == ":memory:":
            return self
        path = lock_path(self.db)
        path.parent.mkdir(parents=True, exist_ok=True)
        f = open(path, "a+")  # noqa: SIM115 - held open for the lock's life
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            h = holder(self.db)
            raise StateLocked(
                f"the map database {self.db} is in use by pid {h.get('pid', '?')} (endpoint "
                f"{h.get('endpoint', '?')}): one instance per state folder; stop that one, or give --db another file"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(json.dumps({"pid": os.getpid(), "endpoint": self.endpoint}))
        f.flush()
        self._f = f
        return self

    def close(self) -> None:
        if self._f is not None:
            self._f.close()  # the flock goes with the file
            self._f = None

    def __enter__(self) -> StateLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.close()


def held_by_parent(db: str) -> bool:
    """The lock is held, by this process's parent (a planner under ``roomhear up``)."""
    return holder(db).get("pid") == os.getppid() and is_held(db)


def is_held(db: str) -> bool:
    try:
        with open(lock_path(db)) as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f, fcntl.LOCK_UN)
            return False
    except OSError:
        return False
