"""Job records and the work queue in one SQLite file (sqlite-utils, WAL, busy timeout).

The `jobs` table is the queue. A worker claims the oldest queued job in one `BEGIN IMMEDIATE`
transaction (SQLite's write lock makes the claim atomic across processes), takes a lease
(`lease_until`, epoch seconds) and renews it with a heartbeat. Every write a worker makes after
the claim is conditional on `worker = <its id> AND status = 'running'`, so a worker that lost its
lease can never overwrite the job's new owner. The supervisor puts back jobs whose worker died
or whose lease ran out, and fails them after `max_attempts` claims. `events` keeps an audit trail
(claimed, released, requeued, succeeded, ...) that tests use to prove no job ran twice at once.
"""
from __future__ import annotations

import json
import secrets
import sqlite3
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import sqlite_utils

from .faults import FAULTS

STATUSES = ("queued", "running", "succeeded", "failed", "cancelled")
TERMINAL = ("succeeded", "failed", "cancelled")

_JOB_COLUMNS = {
    "id": str, "status": str, "progress": float, "simulated_time": float, "end_time": float,
    "scene": str, "scene_hash": str, "engine_version": str, "preset": str, "request": str,
    "idempotency_key": str, "cached": int, "cached_from": str, "attempts": int,
    "worker": str, "worker_pid": int, "lease_until": float, "cancel_requested": int,
    "result": str, "error": str, "result_path": str,
    "created_at": float, "started_at": float, "finished_at": float, "updated_at": float,
    # an ensemble is a parent record (kind 'ensemble', never claimed: its status and result are
    # derived from its members) and member jobs that name it as their parent
    "kind": str, "parent": str, "members": str,
    "live": str,   # a running job's v(t) so far, JSON [[t s, v m/s], ...], written with the heartbeat
    "label": str,  # the submitter's free text (POST /jobs "label"): shown in listings, searched by GET /jobs?q=
    "client": str,  # who submitted it (remote address): the per-client admission cap counts by it
    # the result file as written (checked when read and before the cache shares it); a file
    # found bad gets result_corrupt (the reason) and is never shared again
    "result_size": int, "result_sha256": str, "result_corrupt": str,
    # bytes its result file needs while written (service.scenes.result_bytes; raised after a write
    # that ran out of room): a worker claims the job only when this fits the data folder
    "need_bytes": int,
}
# claims keep this share of room beyond each job's estimate (the estimate is an upper bound of the
# arrays; this covers the sidecar, the database's growth and figures rendered meanwhile)
SPACE_MARGIN = 1.25
_JSON_COLUMNS = ("result", "error", "request", "scene", "members")


class QueueFull(Exception):
    """Admission refused: the queue, or this client's share of it, is at its cap."""

    def __init__(self, scope: str, limit: int, queued: int, adding: int):
        super().__init__(f"{scope} queue at {queued} of {limit} jobs")
        self.scope, self.limit, self.queued, self.adding = scope, limit, queued, adding


def new_job_id() -> str:
    """16 hex digits: unguessable enough for a lab, and safe in paths (checked by is_job_id)."""
    return secrets.token_hex(8)


def is_job_id(text: str) -> bool:
    return len(text) == 16 and all(c in "0123456789abcdef" for c in text)


class Store:
    """Thread-safe access to the job database: one sqlite3 connection per thread."""

    def __init__(self, path: str | Path, busy_timeout_s: float = 15.0):
        self.path = Path(path)
        self.busy_timeout_s = busy_timeout_s
        self._local = threading.local()

    # -- connection and schema -------------------------------------------------------------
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

    def init(self) -> Store:
        """Create the file, enable WAL and create tables and indexes (idempotent)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        db = self.db
        db.enable_wal()
        with self._write():
            if "jobs" not in db.table_names():
                db["jobs"].create(_JOB_COLUMNS, pk="id", defaults={
                    "progress": 0.0, "simulated_time": 0.0, "cached": 0, "attempts": 0,
                    "cancel_requested": 0}, not_null={"status", "scene", "scene_hash", "created_at"})
                db["jobs"].create_index(["status", "created_at"])
                db["jobs"].create_index(["scene_hash", "engine_version", "status"])
                db["jobs"].create_index(["idempotency_key"], unique=True)
            else:  # a database made by an older version: add the columns it lacks
                have = set(db["jobs"].columns_dict)
                for col, typ in _JOB_COLUMNS.items():
                    if col not in have:
                        db["jobs"].add_column(col, typ)
            if "events" not in db.table_names():
                db["events"].create({"id": int, "job_id": str, "at": float, "kind": str,
                                     "worker": str, "detail": str}, pk="id")
                db["events"].create_index(["job_id"])
        self.prune_groups()
        return self

    class _Tx:
        def __init__(self, db: sqlite_utils.Database):
            self.db = db

        def __enter__(self):
            # IMMEDIATE takes the write lock now, so read-then-write is atomic across processes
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

        def __exit__(self, exc_type, exc, tb):
            if exc_type is not None:
                self._rollback()
                if issubclass(exc_type, sqlite3.OperationalError):
                    FAULTS.record("store", str(exc))
                return False
            try:
                self.db.execute("COMMIT")
            except sqlite3.Error as e:
                self._rollback()
                FAULTS.record("store", str(e))
                raise
            FAULTS.clear("store")
            return False

    def _write(self) -> Store._Tx:
        return Store._Tx(self.db)

    def _log(self, db, job_id: str, kind: str, worker: str | None = None, detail: str = "") -> None:
        db.execute("INSERT INTO events (job_id, at, kind, worker, detail) VALUES (?, ?, ?, ?, ?)",
                   [job_id, time.time(), kind, worker, detail])

    @staticmethod
    def _decode(row: dict | None) -> dict | None:
        if row is None:
            return None
        out = dict(row)
        for k in _JSON_COLUMNS:
            if out.get(k) is not None:
                out[k] = json.loads(out[k])
        out["cached"] = bool(out.get("cached"))
        out["cancel_requested"] = bool(out.get("cancel_requested"))
        return out

    def _one(self, sql: str, params: Iterable = ()) -> dict | None:
        rows = list(self.db.query(sql, list(params)))
        return rows[0] if rows else None

    # -- reads -----------------------------------------------------------------------------
    def get(self, job_id: str) -> dict | None:
        return self._decode(self._one("SELECT * FROM jobs WHERE id = ?", [job_id]))

    def by_idempotency_key(self, key: str) -> dict | None:
        return self._decode(self._one("SELECT * FROM jobs WHERE idempotency_key = ?", [key]))

    def find_succeeded(self, scene_hash: str, engine_version: str) -> dict | None:
        """The oldest succeeded, non-cached job for this scene and engine version (a cache hit)."""
        return self._decode(self._one(
            "SELECT * FROM jobs WHERE scene_hash = ? AND engine_version = ? AND status = 'succeeded' "
            "AND result_path IS NOT NULL AND result_corrupt IS NULL ORDER BY cached, created_at LIMIT 1",
            [scene_hash, engine_version]))

    def members(self, parent_id: str) -> list:
        """The member jobs of an ensemble, in member order."""
        rows = {r["id"]: self._decode(r) for r in self.db.query("SELECT * FROM jobs WHERE parent = ?", [parent_id])}
        parent = self.get(parent_id)
        return [rows[i] for i in (parent or {}).get("members") or [] if i in rows]

    def list(self, status: str | None = None, limit: int = 50, offset: int = 0,
             q: str | None = None) -> tuple[list, int]:
        """(jobs newest first, total matching); members of an ensemble are listed through it.
        q: text each listed job has in its label, id, nose or preset (case-insensitive)."""
        where, params = "WHERE parent IS NULL", []
        if status:
            where, params = where + " AND status = ?", params + [status]
        if q:
            like = "%" + q.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"
            where += (" AND (label LIKE ? ESCAPE '\\' OR id LIKE ? ESCAPE '\\' OR preset LIKE ? ESCAPE '\\'"
                      " OR json_extract(scene, '$.projectile.nose') LIKE ? ESCAPE '\\')")
            params += [like] * 4
        total = self._one(f"SELECT count(*) AS n FROM jobs {where}", params)["n"]
        rows = self.db.query(f"SELECT * FROM jobs {where} ORDER BY created_at DESC, rowid DESC "
                             f"LIMIT ? OFFSET ?", params + [limit, offset])
        return [self._decode(r) for r in rows], total

    def recent_runs(self, n: int = 20) -> list:
        """The newest n simulated (not cached) results: what the estimate of a new job's wall time
        learns this service's speed from."""
        rows = self.db.query("SELECT result FROM jobs WHERE status = 'succeeded' AND cached = 0 AND kind IS NULL "
                             "AND result IS NOT NULL ORDER BY finished_at DESC LIMIT ?", [n])
        return [json.loads(r["result"]) for r in rows]

    def counts(self) -> dict:
        """Jobs by status (ensemble members counted, their parent records not: they run nothing)."""
        out = {s: 0 for s in STATUSES}
        for r in self.db.query("SELECT status, count(*) AS n FROM jobs WHERE kind IS NULL GROUP BY status"):
            out[r["status"]] = r["n"]
        return out

    def events(self, job_id: str | None = None) -> list:
        if job_id is None:
            return list(self.db.query("SELECT * FROM events ORDER BY id"))
        return list(self.db.query("SELECT * FROM events WHERE job_id = ? ORDER BY id", [job_id]))

    # -- submission ------------------------------------------------------------------------
    def insert(self, record: dict, members: Iterable[dict] = (), admit: tuple | None = None) -> tuple[dict, bool]:
        """Insert a new job (with an ensemble's member jobs, in the same transaction); returns
        (job, created). With an idempotency key already used, returns the existing job and
        created=False (the unique index settles concurrent retries). admit = (client, max_queued,
        max_queued_per_client): raise QueueFull, inside the same write transaction (so concurrent
        posts cannot overshoot), when the queued jobs this adds would pass either cap."""
        now = time.time()

        def row_of(rec: dict) -> dict:
            row = {k: rec.get(k) for k in _JOB_COLUMNS if k in rec}
            for k in _JSON_COLUMNS:
                if k in row and row[k] is not None and not isinstance(row[k], str):
                    row[k] = json.dumps(row[k])
            row.setdefault("created_at", now)
            row["updated_at"] = now
            row.setdefault("status", "queued")
            return row

        row = row_of(record)
        mrows = [row_of({**m, "parent": row["id"]}) for m in members]
        try:
            with self._write() as db:
                if admit is not None:
                    self._admit([row, *mrows], *admit)
                db["jobs"].insert(row)
                self._log(db, row["id"], "cached" if row.get("cached") else "submitted")
                for mrow in mrows:
                    db["jobs"].insert(mrow)
                    self._log(db, mrow["id"], "cached" if mrow.get("cached") else "submitted", None,
                              f"member of {row['id']}")
        except sqlite3.IntegrityError:
            key = row.get("idempotency_key")
            existing = self.by_idempotency_key(key) if key else None
            if existing is None:
                raise
            return existing, False
        return self.get(row["id"]), True

    def queued(self, client: str | None = None) -> int:
        """Queued simulation jobs (ensemble members counted, their parents not), of one client or all."""
        sql = "SELECT count(*) AS n FROM jobs WHERE status = 'queued' AND kind IS NULL"
        return self._one(sql + (" AND client = ?" if client is not None else ""),
                         [client] if client is not None else [])["n"]

    def _admit(self, rows: list, client: str | None, max_queued: int, max_per_client: int) -> None:
        adding = sum(1 for r in rows if r.get("status") == "queued" and r.get("kind") is None)
        if adding == 0:  # a cached answer queues nothing
            return
        caps = [("the service's", max_queued, self.queued())]
        if client is not None:
            caps.append(("this client's", max_per_client, self.queued(client)))
        for scope, limit, n in caps:  # too big to ever fit first: waiting would not help
            if adding > limit:
                raise QueueFull(scope, limit, n, adding)
        for scope, limit, n in caps:
            if n + adding > limit:
                raise QueueFull(scope, limit, n, adding)

    # -- worker side -----------------------------------------------------------------------
    def claim(self, worker: str, pid: int, lease_s: float, room: int | None = None) -> dict | None:
        """Atomically take the oldest queued job, skipping scenes another worker is running now
        (the duplicate then finds that run's result in the cache instead of running again).
        room: bytes the data folder can give results (free space above the minimum); then only a
        job whose need_bytes (x SPACE_MARGIN) fits beside what the running jobs will write is
        taken, so no job runs only to find no room for its result."""
        now = time.time()
        with self._write() as db:
            # a queued job with a cancel request (put back by an older version) is cancelled, never run
            for r in list(db.query("SELECT id FROM jobs WHERE status = 'queued' AND cancel_requested = 1")):
                db.execute("UPDATE jobs SET status = 'cancelled', finished_at = ?, updated_at = ? WHERE id = ?",
                           [now, now, r["id"]])
                self._log(db, r["id"], "cancelled", worker, "cancel requested while it was queued again")
            fits, params = "", []
            if room is not None:
                fits, params = " AND COALESCE(need_bytes, 0) * ? <= ?", [SPACE_MARGIN, room - self.reserved(db)]
            rows = list(db.query(
                "SELECT id FROM jobs j WHERE status = 'queued' AND kind IS NULL AND NOT EXISTS ("
                " SELECT 1 FROM jobs r WHERE r.status = 'running' AND r.scene_hash = j.scene_hash"
                f" AND r.engine_version = j.engine_version){fits} ORDER BY created_at, rowid LIMIT 1", params))
            if not rows:
                return None
            job_id = rows[0]["id"]
            db.execute(
                "UPDATE jobs SET status = 'running', worker = ?, worker_pid = ?, lease_until = ?, "
                "attempts = attempts + 1, progress = 0, simulated_time = 0, live = NULL, "
                "started_at = ?, updated_at = ? WHERE id = ? AND status = 'queued'",
                [worker, pid, now + lease_s, now, now, job_id])
            self._log(db, job_id, "claimed", worker)
        return self.get(job_id)

    def reserved(self, db=None) -> float:
        """Room the running jobs' results will take (x SPACE_MARGIN), bytes."""
        row = list((db or self.db).query("SELECT COALESCE(SUM(need_bytes), 0) AS b FROM jobs "
                                         "WHERE status = 'running' AND kind IS NULL"))[0]
        return row["b"] * SPACE_MARGIN

    def space_blocked(self, room: int) -> dict | None:
        """The oldest queued job whose result cannot fit in room (beside the running jobs'), with
        `need` and `room_left` (bytes), or None when every queued job fits."""
        left = room - self.reserved()
        row = self._one("SELECT id, need_bytes FROM jobs WHERE status = 'queued' AND kind IS NULL "
                        "AND COALESCE(need_bytes, 0) * ? > ? ORDER BY created_at, rowid LIMIT 1",
                        [SPACE_MARGIN, left])
        if row is None:
            return None
        return {"id": row["id"], "need": int(row["need_bytes"] * SPACE_MARGIN), "room_left": int(left)}

    def heartbeat(self, job_id: str, worker: str, lease_s: float,
                  progress: float | None = None, simulated_time: float | None = None,
                  live: list | None = None) -> tuple[bool, bool]:
        """Renew the lease (and record progress, and the v(t) rows so far); returns (still owned,
        cancel requested)."""
        now = time.time()
        sets, params = ["lease_until = ?", "updated_at = ?"], [now + lease_s, now]
        if progress is not None:
            sets += ["progress = ?", "simulated_time = ?"]
            params += [float(min(max(progress, 0.0), 1.0)), float(simulated_time or 0.0)]
        if live is not None:
            sets.append("live = ?")
            params.append(json.dumps([[float(t), float(v)] for t, v in live]))
        cur = self.db.execute(f"UPDATE jobs SET {', '.join(sets)} WHERE id = ? AND worker = ? "
                              f"AND status = 'running'", params + [job_id, worker])
        if cur.rowcount == 0:
            return False, False
        row = self._one("SELECT cancel_requested FROM jobs WHERE id = ?", [job_id])
        return True, bool(row and row["cancel_requested"])

    def _finish(self, job_id: str, worker: str, status: str, event: str, **fields) -> bool:
        now = time.time()
        fields.update(status=status, finished_at=now, updated_at=now, lease_until=None)
        for k in ("result", "error"):
            if k in fields and fields[k] is not None:
                fields[k] = json.dumps(fields[k])
        sets = ", ".join(f"{k} = ?" for k in fields)
        with self._write() as db:
            cur = db.execute(f"UPDATE jobs SET {sets} WHERE id = ? AND worker = ? AND status = 'running'",
                             list(fields.values()) + [job_id, worker])
            if cur.rowcount:
                self._log(db, job_id, event, worker)
        return cur.rowcount == 1

    def succeed(self, job_id: str, worker: str, result: dict, result_path: str,
                cached_from: str | None = None, result_size: int | None = None,
                result_sha256: str | None = None) -> bool:
        return self._finish(job_id, worker, "succeeded", "succeeded", result=result, result_path=result_path,
                            progress=1.0, simulated_time=result.get("simulated_time", 0.0),
                            cached=int(cached_from is not None), cached_from=cached_from,
                            result_size=result_size, result_sha256=result_sha256)

    def mark_corrupt(self, job_id: str, reason: str) -> None:
        """Record that a succeeded job's result file is bad: never shared by the cache again."""
        with self._write() as db:
            cur = db.execute("UPDATE jobs SET result_corrupt = ?, updated_at = ? WHERE id = ? "
                             "AND result_corrupt IS NULL", [reason[:500] or "corrupt", time.time(), job_id])
            if cur.rowcount:
                self._log(db, job_id, "result-corrupt", None, reason[:500])

    def fail(self, job_id: str, worker: str, problem: dict) -> bool:
        return self._finish(job_id, worker, "failed", "failed", error=problem)

    def cancelled(self, job_id: str, worker: str) -> bool:
        return self._finish(job_id, worker, "cancelled", "cancelled")

    def release(self, job_id: str, worker: str, need_bytes: int | None = None, why: str = "") -> bool:
        """Give a running job back to the queue (service shutdown, no room for its result); the
        claim does not count. need_bytes raises the job's space estimate (never lowers it), so it
        is claimed again only once that much room is back. A job whose cancel was requested is
        never put back: it ends cancelled."""
        now = time.time()
        with self._write() as db:
            cur = db.execute(
                "UPDATE jobs SET status = 'cancelled', worker = NULL, worker_pid = NULL, lease_until = NULL, "
                "finished_at = ?, updated_at = ? "
                "WHERE id = ? AND worker = ? AND status = 'running' AND cancel_requested = 1", [now, now, job_id, worker])
            if cur.rowcount:
                self._log(db, job_id, "cancelled", worker, "cancel requested; stopped by a shutdown")
                return True
            cur = db.execute(
                "UPDATE jobs SET status = 'queued', worker = NULL, worker_pid = NULL, lease_until = NULL, "
                "attempts = max(attempts - 1, 0), progress = 0, simulated_time = 0, updated_at = ?, "
                "need_bytes = max(COALESCE(need_bytes, 0), ?) "
                "WHERE id = ? AND worker = ? AND status = 'running'", [now, need_bytes or 0, job_id, worker])
            if cur.rowcount:
                self._log(db, job_id, "released", worker, why)
        return cur.rowcount == 1

    # -- client side -----------------------------------------------------------------------
    def request_cancel(self, job_id: str) -> dict | None:
        """Queued: cancelled now. Running: flag it; the worker stops within a heartbeat and ~0.5 s
        (the engine polls should_stop that often), and a release or requeue ends it cancelled."""
        now = time.time()
        with self._write() as db:
            cur = db.execute("UPDATE jobs SET status = 'cancelled', cancel_requested = 1, finished_at = ?, "
                             "updated_at = ? WHERE id = ? AND status = 'queued'", [now, now, job_id])
            if cur.rowcount:
                self._log(db, job_id, "cancelled", None, "while queued")
            else:
                cur = db.execute("UPDATE jobs SET cancel_requested = 1, updated_at = ? "
                                 "WHERE id = ? AND status = 'running'", [now, job_id])
                if cur.rowcount:
                    self._log(db, job_id, "cancel-requested")
        return self.get(job_id)

    def delete(self, job_id: str, members: Iterable[str] = ()) -> dict | None:
        """Remove a finished job's record (an ensemble's with its members, all finished); returns
        the removed row, None if absent or not finished."""
        members = list(members)
        with self._write() as db:
            row = self._one("SELECT * FROM jobs WHERE id = ?", [job_id])
            if row is None or (row["kind"] is None and row["status"] not in TERMINAL) or row["parent"] is not None:
                return None  # a group member goes only with its group
            for m in members:
                r = self._one("SELECT status FROM jobs WHERE id = ? AND parent = ?", [m, job_id])
                if r is not None and r["status"] not in TERMINAL:
                    return None
            for m in members:
                db.execute("DELETE FROM jobs WHERE id = ? AND parent = ?", [m, job_id])
                self._log(db, m, "deleted", None, f"member of {job_id}")
            db.execute("DELETE FROM jobs WHERE id = ?", [job_id])
            self._log(db, job_id, "deleted")
        return self._decode(row)

    def freeze_group_result(self, job_id: str, result: dict) -> dict:
        """Record an ensemble's aggregate the first time it is reported; returns the one recorded
        (an earlier one wins), so what a client once read never changes."""
        with self._write() as db:
            db.execute("UPDATE jobs SET result = ?, updated_at = ? WHERE id = ? AND kind = 'ensemble' "
                       "AND result IS NULL", [json.dumps(result), time.time(), job_id])
        row = self.get(job_id)
        return row["result"] if row and row["result"] is not None else result

    def prune_groups(self) -> list:
        """Delete ensembles none of whose members exist any more (left by older versions, which
        deleted members one by one): such a group would stay queued for ever. Returns their ids."""
        gone = []
        with self._write() as db:
            for r in list(db.query("SELECT id, members FROM jobs WHERE kind = 'ensemble'")):
                ids = json.loads(r["members"] or "[]")
                if ids and not self._one(f"SELECT 1 AS x FROM jobs WHERE id IN ({','.join('?' * len(ids))}) "
                                         f"LIMIT 1", ids):
                    db.execute("DELETE FROM jobs WHERE id = ?", [r["id"]])
                    self._log(db, r["id"], "deleted", None, "its members were all gone")
                    gone.append(r["id"])
        return gone

    # -- supervisor side -------------------------------------------------------------------
    def running(self) -> list:
        return [self._decode(r) for r in self.db.query("SELECT * FROM jobs WHERE status = 'running'")]

    def requeue(self, job_id: str, worker: str | None, reason: str, max_attempts: int) -> str | None:
        """Put back a running job whose worker is gone, or fail it after max_attempts claims.
        Returns the new status, or None if the job had moved on meanwhile."""
        now = time.time()
        with self._write() as db:
            row = self._one("SELECT attempts, cancel_requested FROM jobs WHERE id = ? AND status = 'running' "
                            "AND worker IS ?", [job_id, worker])
            if row is None:
                return None
            if row["cancel_requested"]:
                status, error = "cancelled", None
            elif row["attempts"] >= max_attempts:
                status = "failed"
                error = json.dumps({
                    "type": "tag:pdimpact,2025:worker-lost", "title": "Worker lost", "status": 500,
                    "detail": f"the worker running this job was lost {row['attempts']} times "
                              f"(last: {reason}); giving up after {max_attempts} attempts",
                    "attempts": row["attempts"]})
            else:
                status, error = "queued", None
            db.execute(
                "UPDATE jobs SET status = ?, error = ?, worker = NULL, worker_pid = NULL, lease_until = NULL, "
                "progress = CASE WHEN ? = 'queued' THEN 0 ELSE progress END, "
                "finished_at = CASE WHEN ? = 'queued' THEN NULL ELSE ? END, updated_at = ? WHERE id = ?",
                [status, error, status, status, now, now, job_id])
            self._log(db, job_id, "requeued" if status == "queued" else status, worker, reason)
        return status

    def reap(self, owner_alive: Callable[[dict], bool | None], max_attempts: int) -> list:
        """Requeue running jobs whose worker is gone. owner_alive(job) says True (alive), False
        (dead) or None (unknown: then only an expired lease counts). Returns [(id, new status)]."""
        now, out = time.time(), []
        for job in self.running():
            alive = owner_alive(job)
            if alive is False:
                reason = "worker process died"
            elif (job["lease_until"] or 0) < now and alive is not True:
                reason = "lease expired"
            else:
                continue
            status = self.requeue(job["id"], job["worker"], reason, max_attempts)
            if status:
                out.append((job["id"], status))
        return out
