"""The work queue: the `jobs` table's queued rows, claimed under a lease.

A worker claims the oldest queued job in one `BEGIN IMMEDIATE` transaction (SQLite's write lock
makes the claim atomic across processes), takes a lease (`lease_until`, epoch seconds) and renews
it with a heartbeat. Every write a worker makes after the claim is conditional on
`worker = <its id> AND status = 'running'`, so a worker that lost its lease can never overwrite
the job's new owner. The supervisor puts back jobs whose worker died or whose lease ran out, and
fails them after `max_attempts` claims. A job that ends tells its group (service.jobs.groups).
"""
from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Any

import sqlite_utils

from .database import JobDatabase, decode, log_event
from .groups import member_ended

# claims keep this share of room beyond each job's estimate (the estimate is an upper bound of the
# arrays; this covers the sidecar, the database's growth and figures rendered meanwhile)
SPACE_MARGIN = 1.25


class Queue(JobDatabase):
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
                log_event(db, r["id"], "cancelled", worker, "cancel requested while it was queued again")
                member_ended(db, r["id"])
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
            log_event(db, job_id, "claimed", worker)
        return self.get(job_id)

    def reserved(self, db: sqlite_utils.Database | None = None) -> float:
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
        sets = ["lease_until = ?", "updated_at = ?"]
        params: list[Any] = [now + lease_s, now]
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

    # -- a claimed job's end ---------------------------------------------------------------
    def _finish(self, job_id: str, worker: str, status: str, event: str, **fields: Any) -> bool:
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
                log_event(db, job_id, event, worker)
                member_ended(db, job_id)
        return cur.rowcount == 1

    def succeed(self, job_id: str, worker: str, result: dict, result_path: str,
                cached_from: str | None = None, result_size: int | None = None,
                result_sha256: str | None = None) -> bool:
        return self._finish(job_id, worker, "succeeded", "succeeded", result=result, result_path=result_path,
                            progress=1.0, simulated_time=result.get("simulated_time", 0.0),
                            cached=int(cached_from is not None), cached_from=cached_from,
                            result_size=result_size, result_sha256=result_sha256)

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
                log_event(db, job_id, "cancelled", worker, "cancel requested; stopped by a shutdown")
                member_ended(db, job_id)
                return True
            cur = db.execute(
                "UPDATE jobs SET status = 'queued', worker = NULL, worker_pid = NULL, lease_until = NULL, "
                "attempts = max(attempts - 1, 0), progress = 0, simulated_time = 0, updated_at = ?, "
                "need_bytes = max(COALESCE(need_bytes, 0), ?) "
                "WHERE id = ? AND worker = ? AND status = 'running'", [now, need_bytes or 0, job_id, worker])
            if cur.rowcount:
                log_event(db, job_id, "released", worker, why)
        return cur.rowcount == 1

    # -- the supervisor's side -------------------------------------------------------------
    def running(self) -> list[dict]:
        return [decode(r) for r in self.db.query("SELECT * FROM jobs WHERE status = 'running'")]

    def requeue(self, job_id: str, worker: str | None, reason: str, max_attempts: int) -> str | None:
        """Put back a running job whose worker is gone, or fail it after max_attempts claims.
        Returns the new status, or None if the job had moved on meanwhile."""
        now = time.time()
        with self._write() as db:
            row = self._one("SELECT attempts, cancel_requested FROM jobs WHERE id = ? AND status = 'running' "
                            "AND worker IS ?", [job_id, worker])
            if row is None:
                return None
            error: str | None = None
            if row["cancel_requested"]:
                status = "cancelled"
            elif row["attempts"] >= max_attempts:
                status = "failed"
                error = json.dumps({
                    "type": "tag:pdimpact,2025:worker-lost", "title": "Worker lost", "status": 500,
                    "detail": f"the worker running this job was lost {row['attempts']} times "
                              f"(last: {reason}); giving up after {max_attempts} attempts",
                    "attempts": row["attempts"]})
            else:
                status = "queued"
            db.execute(
                "UPDATE jobs SET status = ?, error = ?, worker = NULL, worker_pid = NULL, lease_until = NULL, "
                "progress = CASE WHEN ? = 'queued' THEN 0 ELSE progress END, "
                "finished_at = CASE WHEN ? = 'queued' THEN NULL ELSE ? END, updated_at = ? WHERE id = ?",
                [status, error, status, status, now, now, job_id])
            log_event(db, job_id, "requeued" if status == "queued" else status, worker, reason)
            if status != "queued":
                member_ended(db, job_id)
        return status

    def reap(self, owner_alive: Callable[[dict], bool | None], max_attempts: int) -> list[tuple[str, str]]:
        """Requeue running jobs whose worker is gone. owner_alive(job) says True (alive), False
        (dead) or None (unknown: then only an expired lease counts). Returns [(id, new status)]."""
        now, out = time.time(), []
        for job in self.running():
            alive = owner_alive(job)
            if alive is False:
                # past its lease the worker had stopped its heartbeat: the supervisor kills a hung one
                reason = ("worker process died after its lease expired (no heartbeat: a hung worker is killed)"
                          if (job["lease_until"] or 0) < now else "worker process died")
            elif (job["lease_until"] or 0) < now and alive is not True:
                reason = "lease expired"
            else:
                continue
            status = self.requeue(job["id"], job["worker"], reason, max_attempts)
            if status:
                out.append((job["id"], status))
        return out
