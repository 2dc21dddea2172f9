"""The persisted map: SQLite, one row per mission, written atomically.

SQLite's transactions make every write all-or-nothing (a kill mid-write leaves
the previous row readable), WAL mode lets map queries read while the mission
writes, and the file survives a restart of the planner service.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

SCHEMA_SQL = """
CREATE TABLE IF NOT EXISTS missions (
    id TEXT PRIMARY KEY,
    started REAL NOT NULL,
    updated REAL NOT NULL,
    status TEXT NOT NULL,
    config TEXT NOT NULL,
    map TEXT NOT NULL,
    result TEXT
)
"""


class MapStore:
    def __init__(self, path: str | Path) -> None:
        self.path = str(path)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute(SCHEMA_SQL)

    def begin(self, mission_id: str, config: dict[str, Any], snapshot: dict[str, Any]) -> None:
        now = time.time()
        with self._lock, self._db:
            self._db.execute(
                "INSERT INTO missions (id, started, updated, status, config, map) VALUES (?, ?, ?, ?, ?, ?)",
                (mission_id, now, now, snapshot["status"], json.dumps(config), json.dumps(snapshot)),
            )

    def save(self, mission_id: str, snapshot: dict[str, Any], result: dict[str, Any] | None = None) -> None:
        with self._lock, self._db:
            self._db.execute(
                "UPDATE missions SET updated = ?, status = ?, map = ?, result = COALESCE(?, result) WHERE id = ?",
                (
                    time.time(),
                    snapshot["status"],
                    json.dumps(snapshot),
                    json.dumps(result) if result else None,
                    mission_id,
                ),
            )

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
