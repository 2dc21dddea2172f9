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

Every observation row carries a CRC-32 of its mission, number and bytes, and a mission's state
counts its observations: a resumed mission's journal must be whole (numbered 0..n-1 without a gap,
at least as many as its state counts, every checksum right), or the mission is not resumed.
A database that cannot be read at all (a damaged header, a truncated file, a row that is not
JSON) is moved aside whole by ``open_store``, with the reason, and a new one is started: the
planner comes up, never crash-loops on its own file.

Each mission also keeps its identity (the rig file's hash and the base's
odometry frame), so that a planner resumes it only on the robot and in the
frame it started in, and the robot's emergency-stop latch is kept here too, so
that a restarted planner is as latched as the one that stopped.
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
import time
import zlib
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
    crc INTEGER,
    PRIMARY KEY (mission_id, seq)
);
"""


RESUMABLE = tuple(s.value for s in _RESUMABLE)  # the stored column's values of a mission that can resume
ABANDONED = MissionStatus.ABANDONED


class DamagedStore(Exception):
    """The database cannot be read as a map database (``MapStore.check``)."""


def _crc(mission_id: str, seq: int, data: bytes) -> int:
    return zlib.crc32(data, zlib.crc32(f"{mission_id}/{seq}/".encode()))


def _journal_damage(mission_id: str, rows: list[Any], counted: int) -> str | None:
    """What is wrong with a mission's observation rows ``(seq, data, crc)`` (None: they are whole)."""
    for i, (seq, data, crc) in enumerate(rows):
        if seq != i:
            return f"observation {i} is missing (the next row is {seq})"
        if crc is not None and crc != _crc(mission_id, seq, data):
            return f"observation {seq} fails its checksum"
    if len(rows) < counted:
        return f"{counted} observations were logged, {len(rows)} are there"
    return None


def open_store(path: str | Path) -> tuple[MapStore, str | None]:
    """The map database at ``path``, and None; or, if it cannot be read, a new one there and why the
    old one was moved aside (to ``<path>.damaged-<unix time>``, with its WAL and shared-memory files)."""
    try:
        store = MapStore(path)
    except sqlite3.DatabaseError as exc:
        why = f"{type(exc).__name__}: {exc}"
    else:
        try:
            store.check()
            return store, None
        except DamagedStore as exc:
            why = str(exc)
            store.close()
    if str(path) == ":memory:":
        raise DamagedStore(why)
    aside = f"{path}.damaged-{int(time.time())}"
    for suffix in ("", "-wal", "-shm"):
        if os.path.exists(f"{path}{suffix}"):
            os.replace(f"{path}{suffix}", f"{aside}{suffix}")
    return MapStore(path), f"the map database {path} is damaged ({why}); moved aside to {aside}, starting a new one"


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
        for col in ("state", "identity", "ledger"):  # a database from before resumable missions, or these
            if col not in cols:
                self._db.execute(f"ALTER TABLE missions ADD COLUMN {col} TEXT")
        if "crc" not in {r[1] for r in self._db.execute("PRAGMA table_info(observations)")}:
            self._db.execute("ALTER TABLE observations ADD COLUMN crc INTEGER")  # older rows: NULL, unchecked

    def check(self) -> None:
        """Read everything a planner reads at start; ``DamagedStore`` saying what is wrong, if anything.

        SQLite's own check of its pages, then every mission row's JSON: what a restarted planner
        parses first (the latest map, an unfinished mission's config and state)."""
        with self._lock:
            try:
                ok = self._db.execute("PRAGMA quick_check").fetchone()
                if not ok or ok[0] != "ok":
                    raise DamagedStore(f"SQLite's check: {ok[0] if ok else 'no answer'}")
                rows = self._db.execute(
                    "SELECT id, config, map, result, state, identity, ledger FROM missions"
                ).fetchall()
                self._db.execute("SELECT robot, estopped FROM latch").fetchall()
            except sqlite3.DatabaseError as exc:
                raise DamagedStore(f"{type(exc).__name__}: {exc}") from None
        for row in rows:
            for name, text in zip(("config", "map", "result", "state", "identity", "ledger"), row[1:], strict=True):
                if text is None and name in ("result", "state", "identity", "ledger"):
                    continue
                try:
                    json.loads(text)
                except (TypeError, ValueError) as exc:
                    raise DamagedStore(f"mission {row[0]}: its {name} is not JSON ({exc})") from None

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

    def set_ledger(self, mission_id: str, counters: dict[str, Any]) -> None:
        """What the rig has done so far (``mission.Counters``), after every sweep: what a restart loses."""
        with self._lock, self._transaction():
            self._db.execute("UPDATE missions SET ledger = ? WHERE id = ?", (json.dumps(counters), mission_id))

    def ledger(self, mission_id: str) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute("SELECT ledger FROM missions WHERE id = ?", (mission_id,)).fetchone()
        return json.loads(row[0]) if row and row[0] else None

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
                data = journal.dumps(observation[1])
                self._db.execute(
                    "INSERT OR REPLACE INTO observations (mission_id, seq, data, crc) VALUES (?, ?, ?, ?)",
                    (mission_id, observation[0], data, _crc(mission_id, observation[0], data)),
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
                "SELECT seq, data, crc FROM observations WHERE mission_id = ? ORDER BY seq", (row[0],)
            ).fetchall()
        try:
            state = json.loads(row[3]) if row[3] else None
            counted = int(state.get("observations", 0)) if isinstance(state, dict) else 0
        except (ValueError, TypeError, AttributeError):
            raise UnreadableJournal(row[0], "its state is not readable") from None
        if (why := _journal_damage(row[0], obs, counted)) is not None:
            raise UnreadableJournal(row[0], f"its journal is damaged: {why}")
        try:
            observations = [journal.loads(o[1]) for o in obs]
        except journal.UnreadableObservation as exc:
            raise UnreadableJournal(row[0], f"its observations are not readable here: {exc}") from None
        return row[0], json.loads(row[2]), state, observations

    def latest_id(self) -> str | None:
        """The id of the mission started last (None: no mission has run here)."""
        with self._lock:
            row = self._db.execute("SELECT id FROM missions ORDER BY started DESC LIMIT 1").fetchone()
        return str(row[0]) if row else None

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
