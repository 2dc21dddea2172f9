"""The persisted map: SQLite, one row per mission, written atomically.

SQLite's transactions make every write all-or-nothing (a kill mid-write leaves
the previous row readable), WAL mode lets map queries read while the mission
writes, and the file survives a restart of the planner service. Beside the
map, each mission keeps what a restarted planner needs to resume it: its
state (trajectory, counters, the move in progress: JSON) and its observations,
one row each, appended (versioned JSON, ``roomhear_svc.journal``: a newer
planner reads them exactly or refuses them, and never runs what a row holds).
A map, its state and the observation that produced them are written in one
transaction.

Each mission also keeps its identity (the rig file's hash and the base's
odometry frame), so that a planner resumes it only on the robot and in the
frame it started in, and the robot's emergency-stop latch is kept here too, so
that a restarted planner is as latched as the one that stopped.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from roomhear_svc import journal
from roomhear_svc.contracts.status import RESUMABLE as _RESUMABLE
from roomhear_svc.contracts.status import MissionStatus

SCHEMA_SQL = """
CREATE TABLE IF NOT EXISTS missions (
    id TEXT PRIMARY KEY,
    started REAL NOT NULL,
    updated REAL NOT NULL,
    status TEXT NOT NULL,
    config TEXT NOT NULL,
    map TEXT NOT NULL,
    result TEXT,
    state TEXT
);
CREATE TABLE IF NOT EXISTS latch (
    robot TEXT PRIMARY KEY,
    estopped INTEGER NOT NULL,
    updated REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS observations (
    mission_id TEXT NOT NULL,
    seq INTEGER NOT NULL,
    data BLOB NOT NULL,
    PRIMARY KEY (mission_id, seq)
);
"""


RESUMABLE = tuple(s.value for s in _RESUMABLE)  # the stored column's values of a mission that can resume
ABANDONED = MissionStatus.ABANDONED


class UnreadableJournal(Exception):
    def __init__(self, mission_id: str, why: str) -> None:
        super().__init__(f"mission {mission_id}: {why}")
        self.mission_id, self.why = mission_id, why


class MapStore:
    def __init__(self, path: str | Path) -> None:
        self.path = str(path)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(SCHEMA_SQL)
        cols = {r[1] for r in self._db.execute("PRAGMA table_info(missions)")}
        for col in ("state", "identity"):  # a database from before resumable missions, or their identity
            if col not in cols:
                self._db.execute(f"ALTER TABLE missions ADD COLUMN {col} TEXT")

    @contextmanager
    def _transaction(self) -> Iterator[None]:
        """One all-or-nothing write (the connection autocommits otherwise: every statement alone)."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    def begin(
        self, mission_id: str, config: dict[str, Any], snapshot: dict[str, Any], identity: dict[str, Any] | None = None
    ) -> None:
        now = time.time()
        with self._lock, self._transaction():
            self._db.execute(
                "INSERT INTO missions (id, started, updated, status, config, map, identity) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)",
                (
                    mission_id,
                    now,
                    now,
                    snapshot["status"],
                    json.dumps(config),
                    json.dumps(snapshot),
                    json.dumps(identity) if identity is not None else None,
                ),
            )

    def identity(self, mission_id: str) -> dict[str, Any] | None:
        """What a mission was started on (``begin``'s ``identity``), None if it recorded none."""
        with self._lock:
            row = self._db.execute("SELECT identity FROM missions WHERE id = ?", (mission_id,)).fetchone()
        return json.loads(row[0]) if row and row[0] else None

    def set_identity(self, mission_id: str, identity: dict[str, Any]) -> None:
        with self._lock, self._transaction():
            self._db.execute("UPDATE missions SET identity = ? WHERE id = ?", (json.dumps(identity), mission_id))

    def latched(self, robot: str) -> bool:
        with self._lock:
            row = self._db.execute("SELECT estopped FROM latch WHERE robot = ?", (robot,)).fetchone()
        return bool(row and row[0])

    def set_latched(self, robot: str, estopped: bool) -> None:
        with self._lock, self._transaction():
            self._db.execute(
                "INSERT OR REPLACE INTO latch (robot, estopped, updated) VALUES (?, ?, ?)",
                (robot, int(estopped), time.time()),
            )

    def save(
        self,
        mission_id: str,
        snapshot: dict[str, Any] | None,
        result: dict[str, Any] | None = None,
        state: dict[str, Any] | None = None,
        observation: tuple[int, Any] | None = None,
    ) -> None:
        """Map, result, state and a new ``(seq, observation)`` in one transaction (None: unchanged)."""
        with self._lock, self._transaction():
            self._db.execute(
                "UPDATE missions SET updated = ?, status = COALESCE(?, status), map = COALESCE(?, map), "
                "result = COALESCE(?, result), state = COALESCE(?, state) WHERE id = ?",
                (
                    time.time(),
                    snapshot["status"] if snapshot else None,
                    json.dumps(snapshot) if snapshot else None,
                    json.dumps(result) if result else None,
                    json.dumps(state) if state is not None else None,
                    mission_id,
                ),
            )
            if observation is not None:
                self._db.execute(
                    "INSERT OR REPLACE INTO observations (mission_id, seq, data) VALUES (?, ?, ?)",
                    (mission_id, observation[0], journal.dumps(observation[1])),
                )

    def unfinished(self) -> tuple[str, dict[str, Any], dict[str, Any] | None, list[Any]] | None:
        """The latest mission if it never ended (its planner died): id, config, state, observations.

        Raises ``UnreadableJournal`` (with the mission's id) if an observation is one this version
        does not read: such a mission is not resumed.
        """
        with self._lock:
            row = self._db.execute(
                "SELECT id, status, config, state FROM missions ORDER BY started DESC LIMIT 1"
            ).fetchone()
            if not row or row[1] not in RESUMABLE:
                return None
            obs = self._db.execute(
                "SELECT data FROM observations WHERE mission_id = ? ORDER BY seq", (row[0],)
            ).fetchall()
        try:
            observations = [journal.loads(o[0]) for o in obs]
        except journal.UnreadableObservation as exc:
            raise UnreadableJournal(row[0], f"its observations are not readable here: {exc}") from None
        return row[0], json.loads(row[2]), json.loads(row[3]) if row[3] else None, observations

    def latest(self) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute("SELECT map FROM missions ORDER BY started DESC LIMIT 1").fetchone()
        return json.loads(row[0]) if row else None

    def get(self, mission_id: str) -> tuple[dict[str, Any], dict[str, Any] | None] | None:
        with self._lock:
            row = self._db.execute("SELECT map, result FROM missions WHERE id = ?", (mission_id,)).fetchone()
        if not row:
            return None
        return json.loads(row[0]), (json.loads(row[1]) if row[1] else None)

    def close(self) -> None:
        with self._lock:
            self._db.close()
