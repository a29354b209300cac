"""The job database: one SQLite file (sqlite-utils, WAL, busy timeout), one connection per thread,
the `jobs` table's columns, write transactions and the `events` audit trail.

Every concern over the file (records, the queue, admission, groups) derives from JobDatabase, so
they share one connection per thread and one notion of a transaction. `events` keeps an audit
trail (claimed, released, requeued, succeeded, ...) that tests use to prove no job ran twice at once.
"""
from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any, overload

import sqlite_utils

from ..faults import FAULTS

STATUSES = ("queued", "running", "succeeded", "failed", "cancelled")
TERMINAL = ("succeeded", "failed", "cancelled")

JOB_COLUMNS: dict[str, type] = {
    "id": str, "status": str, "progress": float, "simulated_time": float, "end_time": float,
    "scene": str, "scene_hash": str, "engine_version": str, "preset": str, "request": str,
    "idempotency_key": str, "cached": int, "cached_from": str, "attempts": int,
    "worker": str, "worker_pid": int, "lease_until": float, "cancel_requested": int,
    "result": str, "error": str, "result_path": str,
    "created_at": float, "started_at": float, "finished_at": float, "updated_at": float,
    # a group (kind 'ensemble') is a parent record, never claimed, and member jobs that name it as
    # their parent; its end and aggregate are stored once its last member ends (service.jobs.groups)
    "kind": str, "parent": str, "members": str,
    "live": str,   # a running job's v(t) so far, JSON [[t s, v m/s], ...], written with the heartbeat
    "label": str,  # the submitter's free text (POST /jobs "label"): shown in listings, searched by GET /jobs?q=
    "client": str,  # who submitted it (remote address): the per-client admission cap counts by it
    # the result file as written (checked when read and before the cache shares it); a file
    # found bad gets result_corrupt (the reason) and is never shared again
    "result_size": int, "result_sha256": str, "result_corrupt": str,
    # bytes its result file needs while written (service.intake.limits.result_bytes; raised after
    # a write that ran out of room): a worker claims the job only when this fits the data folder
    "need_bytes": int,
}
JSON_COLUMNS = ("result", "error", "request", "scene", "members")


class Transaction:
    """A write transaction: BEGIN IMMEDIATE takes the write lock at once, so read-then-write is
    atomic across processes; store errors are reported to service.faults."""

    def __init__(self, db: sqlite_utils.Database):
        self.db = db

    def __enter__(self) -> sqlite_utils.Database:
        try:
            self.db.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as e:  # locked past the busy timeout, disk full, ...
            FAULTS.record("store", str(e))
            raise
        return self.db

    def _rollback(self) -> None:
        # SQLite may have rolled back by itself (SQLITE_FULL): then there is nothing to undo;
        # never leave the connection inside a transaction, or every later BEGIN fails
        if self.db.conn.in_transaction:
            try:
                self.db.execute("ROLLBACK")
            except sqlite3.Error:
                pass

    def __exit__(self, exc_type, exc, tb) -> None:  # never swallows the exception
        if exc_type is not None:
            self._rollback()
            if issubclass(exc_type, sqlite3.OperationalError):
                FAULTS.record("store", str(exc))
            return
        try:
            self.db.execute("COMMIT")
        except sqlite3.Error as e:
            self._rollback()
            FAULTS.record("store", str(e))
            raise
        FAULTS.clear("store")


@overload
def decode(row: dict) -> dict: ...
@overload
def decode(row: None) -> None: ...
def decode(row: dict | None) -> dict | None:
    """A jobs row as the service uses it: JSON columns parsed, flags as booleans."""
    if row is None:
        return None
    out = dict(row)
    for k in JSON_COLUMNS:
        if out.get(k) is not None:
            out[k] = json.loads(out[k])
    out["cached"] = bool(out.get("cached"))
    out["cancel_requested"] = bool(out.get("cancel_requested"))
    return out


def row_of(rec: dict, now: float) -> dict:
    """A record as a new jobs row: its known columns, JSON columns as text, queued unless told."""
    row = {k: rec.get(k) for k in JOB_COLUMNS if k in rec}
    for k in JSON_COLUMNS:
        if k in row and row[k] is not None and not isinstance(row[k], str):
            row[k] = json.dumps(row[k])
    row.setdefault("created_at", now)
    row["updated_at"] = now
    row.setdefault("status", "queued")
    return row


def log_event(db: sqlite_utils.Database, job_id: str, kind: str, worker: str | None = None, detail: str = "") -> None:
    db.execute("INSERT INTO events (job_id, at, kind, worker, detail) VALUES (?, ?, ?, ?, ?)",
               [job_id, time.time(), kind, worker, detail])


class JobDatabase:
    """Thread-safe access to the job database: one sqlite3 connection per thread."""

    def __init__(self, path: str | Path, busy_timeout_s: float = 15.0):
        self.path = Path(path)
        self.busy_timeout_s = busy_timeout_s
        self._local = threading.local()

    @property
    def db(self) -> sqlite_utils.Database:
        db = getattr(self._local, "db", None)
        if db is None:
            # isolation_level=None: autocommit, transactions only where we BEGIN them explicitly
            conn = sqlite3.connect(str(self.path), timeout=self.busy_timeout_s, isolation_level=None)
            conn.execute(f"PRAGMA busy_timeout = {int(self.busy_timeout_s * 1000)}")
            conn.execute("PRAGMA synchronous = NORMAL")  # WAL + NORMAL: durable at checkpoints, fast
            db = sqlite_utils.Database(conn, execute_plugins=False)
            self._local.db = db
        return db

    def close(self) -> None:
        db = getattr(self._local, "db", None)
        if db is not None:
            db.close()
            self._local.db = None

    def create_tables(self) -> None:
        """Create the file, enable WAL and create tables and indexes (idempotent)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        db = self.db
        db.enable_wal()
        with self._write():
            jobs, events = db.table("jobs"), db.table("events")
            if not jobs.exists():
                jobs.create(JOB_COLUMNS, pk="id", defaults={
                    "progress": 0.0, "simulated_time": 0.0, "cached": 0, "attempts": 0,
                    "cancel_requested": 0}, not_null={"status", "scene", "scene_hash", "created_at"})
                jobs.create_index(["status", "created_at"])
                jobs.create_index(["scene_hash", "engine_version", "status"])
                jobs.create_index(["idempotency_key"], unique=True)
            else:  # a database made by an older version: add the columns it lacks
                have = set(jobs.columns_dict)
                for col, typ in JOB_COLUMNS.items():
                    if col not in have:
                        jobs.add_column(col, typ)
            if not events.exists():
                events.create({"id": int, "job_id": str, "at": float, "kind": str,
                               "worker": str, "detail": str}, pk="id")
                events.create_index(["job_id"])

    def _write(self) -> Transaction:
        return Transaction(self.db)

    def _one(self, sql: str, params: Iterable[Any] = ()) -> dict | None:
        rows = list(self.db.query(sql, list(params)))
        return rows[0] if rows else None

    def _count(self, sql: str, params: Iterable[Any] = ()) -> int:
        row = self._one(sql, params)
        return int(row["n"]) if row else 0

    def get(self, job_id: str) -> dict | None:
        return decode(self._one("SELECT * FROM jobs WHERE id = ?", [job_id]))

    def by_idempotency_key(self, key: str) -> dict | None:
        return decode(self._one("SELECT * FROM jobs WHERE idempotency_key = ?", [key]))

    def events(self, job_id: str | None = None) -> list[dict]:
        if job_id is None:
            return list(self.db.query("SELECT * FROM events ORDER BY id"))
        return list(self.db.query("SELECT * FROM events WHERE job_id = ? ORDER BY id", [job_id]))
