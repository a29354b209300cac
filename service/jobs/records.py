"""Job records as clients see them: look-ups, the listing, the cache's look-up, cancel requests,
deletion and the corrupt-result mark."""
from __future__ import annotations

import builtins
import json
import time
from collections.abc import Iterable
from typing import Any

from .database import STATUSES, TERMINAL, JobDatabase, decode, log_event
from .groups import cancel_open_members, member_ended, settle_guarded


class Records(JobDatabase):
    # -- reads -----------------------------------------------------------------------------
    def find_succeeded(self, scene_hash: str, engine_version: str) -> dict | None:
        """The oldest succeeded, non-cached job for this scene and engine version (a cache hit)."""
        return decode(self._one(
            "SELECT * FROM jobs WHERE scene_hash = ? AND engine_version = ? AND status = 'succeeded' "
            "AND result_path IS NOT NULL AND result_corrupt IS NULL ORDER BY cached, created_at LIMIT 1",
            [scene_hash, engine_version]))

    def list(self, status: str | None = None, limit: int = 50, offset: int = 0,
             q: str | None = None, sweeps: bool = False) -> tuple[builtins.list[dict], int]:
        """(jobs newest first, total matching); members of a group are listed through it.
        q: text each listed job has in its label, id, nose or preset (case-insensitive).
        sweeps: the sweeps only (GET /sweeps); else jobs and ensembles, no sweeps (GET /jobs)."""
        where = "WHERE parent IS NULL AND " + ("kind = 'sweep'" if sweeps else "(kind IS NULL OR kind <> 'sweep')")
        params: builtins.list[Any] = []
        if status:
            where, params = where + " AND status = ?", params + [status]
        if q:
            like = "%" + q.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"
            where += (" AND (label LIKE ? ESCAPE '\\' OR id LIKE ? ESCAPE '\\' OR preset LIKE ? ESCAPE '\\'"
                      " OR json_extract(scene, '$.projectile.nose') LIKE ? ESCAPE '\\')")
            params += [like] * 4
        total = self._count(f"SELECT count(*) AS n FROM jobs {where}", params)
        rows = self.db.query(f"SELECT * FROM jobs {where} ORDER BY created_at DESC, rowid DESC "
                             f"LIMIT ? OFFSET ?", params + [limit, offset])
        return [decode(r) for r in rows], total

    def recent_runs(self, n: int = 20) -> builtins.list[dict]:
        """The newest n simulated (not cached) results: what the estimate of a new job's wall time
        learns this service's speed from."""
        rows = self.db.query("SELECT result FROM jobs WHERE status = 'succeeded' AND cached = 0 AND kind IS NULL "
                             "AND result IS NOT NULL ORDER BY finished_at DESC LIMIT ?", [n])
        return [json.loads(r["result"]) for r in rows]

    def counts(self) -> dict[str, int]:
        """Jobs by status (group members counted, their parent records not: they run nothing)."""
        out = {s: 0 for s in STATUSES}
        for r in self.db.query("SELECT status, count(*) AS n FROM jobs WHERE kind IS NULL GROUP BY status"):
            out[r["status"]] = r["n"]
        return out

    # -- writes a client asks for ------------------------------------------------------------
    def request_cancel(self, job_id: str) -> dict | None:
        """Queued: cancelled now. Running: flag it; the worker stops within a heartbeat and ~0.5 s
        (the engine polls should_stop that often), and a release or requeue ends it cancelled."""
        now = time.time()
        with self._write() as db:
            cur = db.execute("UPDATE jobs SET status = 'cancelled', cancel_requested = 1, finished_at = ?, "
                             "updated_at = ? WHERE id = ? AND status = 'queued'", [now, now, job_id])
            if cur.rowcount:
                log_event(db, job_id, "cancelled", None, "while queued")
                member_ended(db, job_id)
            else:
                cur = db.execute("UPDATE jobs SET cancel_requested = 1, updated_at = ? "
                                 "WHERE id = ? AND status = 'running'", [now, job_id])
                if cur.rowcount:
                    log_event(db, job_id, "cancel-requested")
        return self.get(job_id)

    def cancel_members(self, group_id: str) -> None:
        """Cancel every member of a group that has not ended, in one write: queued ones now,
        running ones flagged (as request_cancel); the group's end is stored if that ended it."""
        with self._write() as db:
            cancel_open_members(db, group_id, f"with its group {group_id}")
            settle_guarded(db, group_id)

    def delete(self, job_id: str, members: Iterable[str] = ()) -> dict | None:
        """Remove a finished job's record (a group's with its members, all finished); returns
        the removed row, None if absent or not finished."""
        members = list(members)
        with self._write() as db:
            row = self._one("SELECT * FROM jobs WHERE id = ?", [job_id])
            if row is None or (row["kind"] is None and row["status"] not in TERMINAL) or row["parent"] is not None:
                return None  # a group member goes only with its group
            # every member, those listed and any added since they were read (a refining sweep's)
            if self._one("SELECT 1 AS x FROM jobs WHERE parent = ? AND status NOT IN (?, ?, ?) LIMIT 1",
                         [job_id, *TERMINAL]):
                return None
            for m in members:
                db.execute("DELETE FROM jobs WHERE id = ? AND parent = ?", [m, job_id])
                log_event(db, m, "deleted", None, f"member of {job_id}")
            db.execute("DELETE FROM jobs WHERE id = ?", [job_id])
            log_event(db, job_id, "deleted")
        return decode(row)

    def mark_corrupt(self, job_id: str, reason: str) -> None:
        """Record that a succeeded job's result file is bad: never shared by the cache again."""
        with self._write() as db:
            cur = db.execute("UPDATE jobs SET result_corrupt = ?, updated_at = ? WHERE id = ? "
                             "AND result_corrupt IS NULL", [reason[:500] or "corrupt", time.time(), job_id])
            if cur.rowcount:
                log_event(db, job_id, "result-corrupt", None, reason[:500])
