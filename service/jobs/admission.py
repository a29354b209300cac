"""Admission: a new job (with a group's members, in the same transaction) enters the store only
within the queue caps, the service's and each client's, checked inside the write transaction so
that concurrent posts cannot overshoot. Idempotency keys make a retried submission return the
job it made the first time."""
from __future__ import annotations

import sqlite3
import time
from collections.abc import Iterable

from .database import JobDatabase, log_event, row_of
from .groups import settle_guarded


class QueueFull(Exception):
    """Admission refused: the queue, or this client's share of it, is at its cap."""

    def __init__(self, scope: str, limit: int, queued: int, adding: int):
        super().__init__(f"{scope} queue at {queued} of {limit} jobs")
        self.scope, self.limit, self.queued, self.adding = scope, limit, queued, adding


class Admission(JobDatabase):
    def insert(self, record: dict, members: Iterable[dict] = (), admit: tuple | None = None) -> tuple[dict, bool]:
        """Insert a new job (with a group's member jobs, in the same transaction); returns
        (job, created). With an idempotency key already used, returns the existing job and
        created=False (the unique index settles concurrent retries). admit = (client, max_queued,
        max_queued_per_client[, reserve]): raise QueueFull, inside the same write transaction (so
        concurrent posts cannot overshoot), when the queued jobs this adds would pass either cap.
        reserve: jobs the record may queue later (a refining sweep's budget, added as it runs
        without a check of its own), counted with these against the caps' size alone."""
        now = time.time()
        row = row_of(record, now)
        mrows = [row_of({**m, "parent": row["id"]}, now) for m in members]
        try:
            with self._write() as db:
                if admit is not None:
                    self._admit([row, *mrows], *admit)
                jobs = db.table("jobs")
                jobs.insert(row)
                log_event(db, row["id"], "cached" if row.get("cached") else "submitted")
                for mrow in mrows:
                    jobs.insert(mrow)
                    log_event(db, mrow["id"], "cached" if mrow.get("cached") else "submitted", None,
                              f"member of {row['id']}")
                if mrows:  # every member shared a cached result: the group ended as it began
                    settle_guarded(db, row["id"])
        except sqlite3.IntegrityError:
            key = row.get("idempotency_key")
            existing = self.by_idempotency_key(key) if key else None
            if existing is None:
                raise
            return existing, False
        job = self.get(row["id"])
        assert job is not None  # just inserted
        return job, True

    def queued(self, client: str | None = None) -> int:
        """Queued simulation jobs (group members counted, their parents not), of one client or all."""
        sql = "SELECT count(*) AS n FROM jobs WHERE status = 'queued' AND kind IS NULL"
        return self._count(sql + (" AND client = ?" if client is not None else ""),
                           [client] if client is not None else [])

    def _admit(self, rows: list[dict], client: str | None, max_queued: int, max_per_client: int,
               reserve: int = 0) -> None:
        adding = sum(1 for r in rows if r.get("status") == "queued" and r.get("kind") is None)
        if adding + reserve == 0:  # a cached answer queues nothing
            return
        caps = [("the service's", max_queued, self.queued())]
        if client is not None:
            caps.append(("this client's", max_per_client, self.queued(client)))
        for scope, limit, n in caps:  # too big to ever fit first: waiting would not help
            if adding + reserve > limit:
                raise QueueFull(scope, limit, n, adding + reserve)
        for scope, limit, n in caps:
            if n + adding > limit:
                raise QueueFull(scope, limit, n, adding)
