"""The daemon's history in SQLite (``<data dir>/replay.sqlite``): sessions, jobs and their event logs.

One connection shared by the daemon's threads behind a lock (WAL journal, so a reader such as the
``sqlite3`` shell never blocks the daemon). Rows are written when something happens (a session is
created, changes state, logs an event; a job progresses) and a session's latest status snapshot is
kept with it, so a restarted daemon lists what ran before and how it ended. Sessions and jobs
that were live when the daemon died are closed on the next open: a session becomes ``stopped``
and a job ``failed``, each with an event saying the daemon restarted.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    recording TEXT NOT NULL,
    state TEXT NOT NULL,
    request_json TEXT NOT NULL,
    ports_json TEXT NOT NULL DEFAULT '{}',
    plan_json TEXT NOT NULL DEFAULT '{}',
    status_json TEXT NOT NULL DEFAULT '{}',
    deleted INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    state TEXT NOT NULL,
    progress REAL,
    message TEXT NOT NULL DEFAULT '',
    request_json TEXT NOT NULL,
    result_json TEXT NOT NULL DEFAULT '{}',
    error TEXT
);
CREATE TABLE IF NOT EXISTS events (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    owner TEXT NOT NULL,
    owner_id TEXT NOT NULL,
    wall REAL NOT NULL,
    t_ns INTEGER,
    recording_s REAL,
    kind TEXT NOT NULL,
    output TEXT,
    detail_json TEXT NOT NULL DEFAULT '{}'
);
CREATE INDEX IF NOT EXISTS events_owner ON events (owner, owner_id, seq);
"""

LIVE_SESSION_STATES = ("ready", "running", "paused")
LIVE_JOB_STATES = ("queued", "running")


def _dump(obj: Any) -> str:
    return json.dumps(obj, separators=(",", ":"), default=str)


class Store:
    """Sessions, jobs and events of one data directory."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=10)
        self._db.row_factory = sqlite3.Row
        with self._lock:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(_SCHEMA)
            row = self._db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            if row is None:
                self._db.execute("INSERT INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            elif int(row[0]) > SCHEMA_VERSION:
                from nav.exceptions import HilnavError

                raise HilnavError(
                    f"{self.path}: history database schema {row[0]} is newer than this hilnav's "
                    f"({SCHEMA_VERSION}); upgrade hilnav or use another --data-dir"
                )
        self._close_orphans()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _exec(self, sql: str, args: tuple = ()) -> sqlite3.Cursor:
        with self._lock:
            return self._db.execute(sql, args)

    def _all(self, sql: str, args: tuple = ()) -> list[sqlite3.Row]:
        with self._lock:
            return self._db.execute(sql, args).fetchall()

    def _close_orphans(self) -> None:
        """Live rows left by a daemon that died: they cannot be resumed, say so and close them."""
        now = time.time()
        q = ",".join("?" * len(LIVE_SESSION_STATES))
        for r in self._all(f"SELECT id FROM sessions WHERE state IN ({q})", LIVE_SESSION_STATES):
            self._exec("UPDATE sessions SET state='stopped', updated_at=? WHERE id=?", (now, r["id"]))
            self.add_event("session", r["id"], "state", detail={  # as the session's own state events
                "message": "stopped", "reason": "the daemon restarted while this session was live"})
        q = ",".join("?" * len(LIVE_JOB_STATES))
        for r in self._all(f"SELECT id FROM jobs WHERE state IN ({q})", LIVE_JOB_STATES):
            self._exec(
                "UPDATE jobs SET state='failed', error=?, updated_at=? WHERE id=?",
                ("the daemon restarted while this job was running; submit it again", now, r["id"]),
            )
            self.add_event("job", r["id"], "state", detail={"state": "failed", "reason": "daemon restarted"})

    # ------------------------------------------------------------------ sessions
    def add_session(
        self, sid: str, recording: str, request: dict, ports: dict, plan: dict, state: str
    ) -> None:
        now = time.time()
        self._exec(
            "INSERT INTO sessions (id, created_at, updated_at, recording, state, request_json, ports_json,"
            " plan_json) VALUES (?,?,?,?,?,?,?,?)",
            (sid, now, now, recording, state, _dump(request), _dump(ports), _dump(plan)),
        )

    def update_session(self, sid: str, *, state: str | None = None, status: dict | None = None) -> None:
        sets, args = ["updated_at=?"], [time.time()]
        if state is not None:
            sets.append("state=?")
            args.append(state)
        if status is not None:
            sets.append("status_json=?")
            args.append(_dump(status))
        self._exec(f"UPDATE sessions SET {', '.join(sets)} WHERE id=?", (*args, sid))

    def delete_session(self, sid: str) -> None:
        """Hide a session from lists (its row and events stay for the record)."""
        self._exec("UPDATE sessions SET deleted=1, updated_at=? WHERE id=?", (time.time(), sid))

    @staticmethod
    def _session(r: sqlite3.Row) -> dict[str, Any]:
        return {
            "id": r["id"],
            "created_at": r["created_at"],
            "updated_at": r["updated_at"],
            "recording": r["recording"],
            "state": r["state"],
            "request": json.loads(r["request_json"]),
            "ports": json.loads(r["ports_json"]),
            "plan": json.loads(r["plan_json"]),
            "status": json.loads(r["status_json"]),
        }

    def session(self, sid: str) -> dict[str, Any] | None:
        rows = self._all("SELECT * FROM sessions WHERE id=? AND deleted=0", (sid,))
        return self._session(rows[0]) if rows else None

    def sessions(self, limit: int = 200) -> list[dict[str, Any]]:
        rows = self._all("SELECT * FROM sessions WHERE deleted=0 ORDER BY created_at DESC LIMIT ?", (limit,))
        return [self._session(r) for r in rows]

    # ------------------------------------------------------------------ jobs
    def add_job(self, jid: str, kind: str, request: dict) -> None:
        now = time.time()
        self._exec(
            "INSERT INTO jobs (id, kind, created_at, updated_at, state, request_json) VALUES (?,?,?,?,?,?)",
            (jid, kind, now, now, "queued", _dump(request)),
        )

    def update_job(self, jid: str, **fields: Any) -> None:
        allowed = {"state", "progress", "message", "result", "error"}
        bad = set(fields) - allowed
        if bad:
            raise KeyError(f"unknown job fields {sorted(bad)}")
        sets, args = ["updated_at=?"], [time.time()]
        for k, v in fields.items():
            sets.append(f"{'result_json' if k == 'result' else k}=?")
            args.append(_dump(v) if k == "result" else v)
        self._exec(f"UPDATE jobs SET {', '.join(sets)} WHERE id=?", (*args, jid))

    @staticmethod
    def _job(r: sqlite3.Row) -> dict[str, Any]:
        return {
            "id": r["id"],
            "kind": r["kind"],
            "created_at": r["created_at"],
            "updated_at": r["updated_at"],
            "state": r["state"],
            "progress": r["progress"],
            "message": r["message"],
            "request": json.loads(r["request_json"]),
            "result": json.loads(r["result_json"]),
            "error": r["error"],
        }

    def job(self, jid: str) -> dict[str, Any] | None:
        rows = self._all("SELECT * FROM jobs WHERE id=?", (jid,))
        return self._job(rows[0]) if rows else None

    def jobs(self, limit: int = 200) -> list[dict[str, Any]]:
        rows = self._all("SELECT * FROM jobs ORDER BY created_at DESC LIMIT ?", (limit,))
        return [self._job(r) for r in rows]

    # ------------------------------------------------------------------ events
    def add_event(
        self,
        owner: str,
        owner_id: str,
        kind: str,
        *,
        t_ns: int | None = None,
        recording_s: float | None = None,
        output: str | None = None,
        detail: Any = None,
    ) -> int:
        cur = self._exec(
            "INSERT INTO events (owner, owner_id, wall, t_ns, recording_s, kind, output, detail_json)"
            " VALUES (?,?,?,?,?,?,?,?)",
            (owner, owner_id, time.time(), t_ns, recording_s, kind, output, _dump(detail or {})),
        )
        return int(cur.lastrowid or 0)

    def events(
        self, owner: str, owner_id: str, after: int = 0, limit: int = 1000, *, newest: bool = False
    ) -> list[dict[str, Any]]:
        """Events after sequence number ``after``, oldest first: the first ``limit`` (or the newest)."""
        rows = self._all(
            f"SELECT * FROM events WHERE owner=? AND owner_id=? AND seq>? ORDER BY seq "
            f"{'DESC' if newest else ''} LIMIT ?",
            (owner, owner_id, after, limit),
        )
        if newest:
            rows.reverse()
        return [
            {
                "seq": r["seq"],
                "wall": r["wall"],
                "t_ns": r["t_ns"],
                "recording_s": r["recording_s"],
                "kind": r["kind"],
                "output": r["output"],
                "detail": json.loads(r["detail_json"]),
            }
            for r in rows
        ]
