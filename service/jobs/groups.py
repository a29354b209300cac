"""Groups: a parent record that runs nothing (kind 'ensemble' or 'sweep') and member jobs that name it as
their parent. While members run, the group's status is derived from theirs; when the last member
ends, the group's end (status, times, the first member's problem) and, for a succeeded group, its
aggregate are stored on the parent once, in the transaction that ended that member. An earlier
stored end wins, so what a client once read never changes.

Ensembles (engine.ensemble aggregates their members) and sweeps (service.jobs.sweeps: the
ballistic curve of engine.sweep from their members) are the kinds; another kind adds its
aggregate to AGGREGATES. A kind in GROWTH may add members instead of ending when the last one
succeeded (a refining sweep's next round), in that same transaction: the group runs on. A kind in
NO_SHOT counts some failed members as done (a sweep's run an engine guard stopped: no shot).
"""
from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Sequence

import sqlite_utils

from .database import TERMINAL, JobDatabase, decode, log_event, row_of

log = logging.getLogger("pdimpact.groups")
GROUP_KINDS = ("ensemble", "sweep")


def _ensemble_aggregate(group: dict, members: list[dict]) -> dict:
    from engine.ensemble import aggregate
    from engine.scene import Scene

    return aggregate(Scene.model_validate(group["scene"]), [m["result"] for m in members])


def _sweep_aggregate(group: dict, members: list[dict]) -> dict:
    from .sweeps import final_document

    return final_document(group, members)


def _sweep_growth(group: dict, members: list[dict]) -> tuple[list[dict], dict] | None:
    from .sweeps import grow

    return grow(group, members)


# kind -> the result of a group whose members all succeeded, from the group's record and theirs
AGGREGATES: dict[str, Callable[[dict, list[dict]], dict]] = {"ensemble": _ensemble_aggregate,
                                                             "sweep": _sweep_aggregate}
# kind -> (new member records, the group's new request) a group whose members all succeeded adds
# instead of ending (a refining sweep's next round), or None: it ends
GROWTH: dict[str, Callable[[dict, list[dict]], tuple[list[dict], dict] | None]] = {"sweep": _sweep_growth}


def _sweep_no_shot(member: dict) -> bool:
    from .sweeps import no_shot

    return no_shot(member)


# kind -> whether a failed member ended in a way its group takes as done (a sweep's run stopped by an
# engine guard is no shot, as in pdimpact sweep: the sweep goes on and lists it in failed_runs)
NO_SHOT: dict[str, Callable[[dict], bool]] = {"sweep": _sweep_no_shot}


def counted(group: dict, members: Sequence[dict]) -> list[str]:
    """Each member's status as its group counts it: a failed member its kind takes as done (NO_SHOT)
    counts as succeeded, unless every member ended so; what group_status is given for a group."""
    done = NO_SHOT.get(group.get("kind") or "")
    if done is not None and members and all(m["status"] == "failed" and done(m) for m in members):
        done = None  # every member stopped so: nothing was measured, the group failed
    return ["succeeded" if done is not None and m["status"] == "failed" and done(m) else m["status"]
            for m in members]


def work_done(members: Sequence[dict], statuses: Sequence[str]) -> float:
    """The sum of the members' progress given their counted statuses: a member counted as succeeded
    (a guard-stopped sweep run among them) as 1."""
    return sum(1.0 if s == "succeeded" else (m["progress"] or 0.0) for m, s in zip(members, statuses))


def first_problem(members: Sequence[dict], statuses: Sequence[str]) -> dict | None:
    """The problem of the first member whose counted status is failed, or None."""
    return next((m["error"] for m, s in zip(members, statuses) if s == "failed"), None)


def cancellable(status: str, members: Sequence[dict]) -> bool:
    """Whether a job or group shown as `status` can still be cancelled: while it has not ended, and
    a group that failed by one member while others have not ended (they stop)."""
    return status not in ("succeeded", "failed") or any(m["status"] not in TERMINAL for m in members)


def group_status(statuses: Sequence[str]) -> str:
    """A group's status from its members': failed as soon as one failed, succeeded once all did,
    cancelled once all ended with one cancelled, running while any runs or ended, else queued."""
    if any(s == "failed" for s in statuses):
        return "failed"
    if statuses and all(s == "succeeded" for s in statuses):
        return "succeeded"
    if any(s == "cancelled" for s in statuses) and all(s in TERMINAL for s in statuses):
        return "cancelled"
    if any(s == "running" for s in statuses) or any(s in TERMINAL for s in statuses):
        return "running"
    return "queued"


def _members(db: sqlite_utils.Database, group: dict) -> list[dict]:
    ids = group.get("members") or []
    rows = {r["id"]: decode(r) for r in db.query("SELECT * FROM jobs WHERE parent = ?", [group["id"]])}
    return [rows[i] for i in ids if i in rows]


def settle(db: sqlite_utils.Database, group_id: str) -> dict | None:
    """Store a group's end once all its members have ended (inside the caller's transaction);
    returns the group's record as stored, or None when it has not ended (or is no group)."""
    group = decode(next(iter(db.query("SELECT * FROM jobs WHERE id = ?", [group_id])), None))
    if group is None or group.get("kind") not in GROUP_KINDS:
        return None
    if group["status"] in TERMINAL:
        return group  # settled before: an earlier end wins
    members = _members(db, group)
    if not members or any(m["status"] not in TERMINAL for m in members):
        return None
    statuses = counted(group, members)
    status = group_status(statuses)
    if status == "succeeded" and group["result"] is None and _grew(db, group, members):
        return None  # a refining sweep added its next round: it runs on
    result = None
    if status == "succeeded":  # one an older version recorded when first read is kept
        result = group["result"] if group["result"] is not None else AGGREGATES[group["kind"]](group, members)
    error = first_problem(members, statuses)
    started = [m["started_at"] for m in members if m["started_at"]]
    finished = [m["finished_at"] for m in members if m["finished_at"]]
    db.execute("UPDATE jobs SET status = ?, result = ?, error = ?, progress = ?, started_at = ?, finished_at = ?, "
               "updated_at = ? WHERE id = ? AND status NOT IN ('succeeded', 'failed', 'cancelled')",
               [status, None if result is None else json.dumps(result), None if error is None else json.dumps(error),
                work_done(members, statuses) / len(members), min(started, default=None),
                max(finished, default=None), time.time(), group_id])
    log_event(db, group_id, status, None, "its last member ended")
    return decode(next(iter(db.query("SELECT * FROM jobs WHERE id = ?", [group_id])), None))


def _grew(db: sqlite_utils.Database, group: dict, members: list[dict]) -> bool:
    """Insert the members the group's kind adds now (GROWTH), appended to its members, with its
    new request; False when it adds none. Inside settle's transaction, so the members that were
    all ended a moment ago gain the new ones atomically: a second settle (another process, or
    the same write again) finds members queued and adds nothing."""
    grow = GROWTH.get(group["kind"])
    added = grow(group, members) if grow is not None else None
    if not added:
        return False
    records, request = added
    now = time.time()
    jobs = db.table("jobs")
    for rec in records:
        jobs.insert(row_of({**rec, "parent": group["id"]}, now))
        log_event(db, rec["id"], "submitted", None, f"member of {group['id']}, added by its refinement")
    ids = [*(group.get("members") or []), *(r["id"] for r in records)]
    db.execute("UPDATE jobs SET members = ?, request = ?, updated_at = ? WHERE id = ?",
               [json.dumps(ids), json.dumps(request), now, group["id"]])
    log_event(db, group["id"], "refined", None, f"{len(records)} member(s) added inside the bracket")
    return True


def settle_guarded(db: sqlite_utils.Database, group_id: str) -> None:
    """settle() inside a write that ended members: a failure here (an aggregate that raises) must
    not undo that write. It is logged, and the group is settled when next read (Groups.settle_group)."""
    db.execute("SAVEPOINT settle_group")
    try:
        settle(db, group_id)
    except Exception as e:
        db.execute("ROLLBACK TO settle_group")
        log.warning("group %s: its end could not be stored now (%s: %s); it is when next read",
                    group_id, type(e).__name__, e)
    db.execute("RELEASE settle_group")


def cancel_open_members(db: sqlite_utils.Database, group_id: str, why: str) -> None:
    """Cancel every member of a group that has not ended (inside the caller's transaction): queued
    ones now, running ones flagged (their worker stops them within about a second)."""
    now = time.time()
    rows = list(db.query("SELECT id, status FROM jobs WHERE parent = ? AND (status = 'queued' OR "
                         "(status = 'running' AND cancel_requested = 0))", [group_id]))  # flagged ones once
    for r in rows:
        if r["status"] == "queued":
            db.execute("UPDATE jobs SET status = 'cancelled', cancel_requested = 1, finished_at = ?, "
                       "updated_at = ? WHERE id = ? AND status = 'queued'", [now, now, r["id"]])
            log_event(db, r["id"], "cancelled", None, f"while queued, {why}")
        else:
            db.execute("UPDATE jobs SET cancel_requested = 1, updated_at = ? WHERE id = ? "
                       "AND status = 'running'", [now, r["id"]])
            log_event(db, r["id"], "cancel-requested", None, why)


def member_ended(db: sqlite_utils.Database, job_id: str) -> None:
    """After a job ended (inside the transaction that ended it): if it was its group's last member
    running, store the group's end. An ensemble's member that failed has failed the ensemble: its
    other members are cancelled, not run for an answer already given (a sweep runs on: its other
    points stand)."""
    row = next(iter(db.query("SELECT parent, status FROM jobs WHERE id = ?", [job_id])), None)
    if row is None or row["parent"] is None:
        return
    if row["status"] == "failed":
        group = next(iter(db.query("SELECT kind FROM jobs WHERE id = ?", [row["parent"]])), None)
        if group is not None and group["kind"] == "ensemble":
            cancel_open_members(db, row["parent"], f"member {job_id} failed the ensemble {row['parent']}")
    settle_guarded(db, row["parent"])


class Groups(JobDatabase):
    def members(self, parent_id: str) -> list[dict]:
        """The member jobs of a group, in member order."""
        parent = self.get(parent_id)
        return _members(self.db, parent) if parent is not None else []

    def settle_group(self, group_id: str) -> dict | None:
        """The group's end, stored now if all its members have ended and it was not yet (groups of
        older versions, or one whose end could not be stored when its last member ended)."""
        with self._write() as db:
            return settle(db, group_id)

    def prune_groups(self) -> list[str]:
        """Delete groups none of whose members exist any more (left by older versions, which
        deleted members one by one): such a group would stay queued for ever. Returns their ids."""
        gone = []
        with self._write() as db:
            for r in list(db.query("SELECT id, members FROM jobs WHERE kind IS NOT NULL AND parent IS NULL")):
                ids = json.loads(r["members"] or "[]")
                if ids and not self._one(f"SELECT 1 AS x FROM jobs WHERE id IN ({','.join('?' * len(ids))}) "
                                         f"LIMIT 1", ids):
                    db.execute("DELETE FROM jobs WHERE id = ?", [r["id"]])
                    log_event(db, r["id"], "deleted", None, "its members were all gone")
                    gone.append(r["id"])
        return gone
