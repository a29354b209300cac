"""The public JSON of job records (contract keys first: docs/service.md)."""
from __future__ import annotations

import sqlite3
from collections.abc import Callable
from datetime import datetime, timezone
from typing import Any

from ..jobs.database import TERMINAL
from ..jobs.groups import counted, first_problem, group_status, work_done
from ..jobs.store import Store
from ..problems import public_problem


def _iso(t: float | None) -> str | None:
    if t is None:
        return None
    return datetime.fromtimestamp(t, timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


Waiting = Callable[[dict], "str | None"]  # the executor's waiting_for(job row)


def job_view(row: dict, with_scene: bool = True, waiting: Waiting | None = None) -> dict:
    """One simulation job; a queued one says what it waits for (`waiting_for`, from the executor)."""
    jid = row["id"]
    base = f"/jobs/{jid}"
    proj = (row["scene"] or {}).get("projectile", {})
    out = {
        "id": jid, "status": row["status"], "progress": row["progress"] or 0.0,
        "result": row["result"] if row["status"] == "succeeded" else None,
        "error": public_problem(row["error"]),
        "simulated_time": row["simulated_time"] or 0.0, "end_time": row["end_time"],
        "cached": row["cached"], "cached_from": row["cached_from"],
        "cancel_requested": row["cancel_requested"], "attempts": row["attempts"] or 0, "worker": row["worker"],
        "waiting_for": waiting(row) if waiting is not None and row["status"] == "queued" else None,
        "nose": proj.get("nose"), "impact_velocity": proj.get("impact_velocity"),
        "preset": row["preset"], "label": row.get("label"), "scene_hash": row["scene_hash"],
        "engine_version": row["engine_version"],
        "created_at": _iso(row["created_at"]), "started_at": _iso(row["started_at"]),
        "finished_at": _iso(row["finished_at"]), "updated_at": _iso(row["updated_at"]),
        "links": {"self": base, "events": f"{base}/events", "cancel": f"{base}/cancel"},
    }
    if row["status"] == "succeeded":
        out["links"].update({k: base + v for k, v in (
            ("residual_velocity", "/residual-velocity"), ("velocity", "/velocity"),
            ("velocity_png", "/velocity.png"), ("velocity_svg", "/velocity.svg"), ("energy_png", "/energy.png"),
            ("energy_svg", "/energy.svg"), ("snapshots", "/snapshots"),
            ("result_h5", "/result.h5"), ("result_xdmf", "/result.xdmf"))})
    if with_scene:
        out["scene"] = row["scene"]
    return out


def ensemble_view(row: dict, members: list, with_scene: bool = True, waiting: Waiting | None = None) -> dict:
    """An ensemble: one job whose status and progress come from its members (each a job of its own,
    linked from `links.members`) while they run, and whose end and aggregate result were stored
    once its last member ended (service.jobs.groups)."""
    status = row["status"] if row["status"] in TERMINAL else group_status([m["status"] for m in members])
    out = job_view({**row, "status": status}, with_scene=with_scene)
    first_queued = next((m for m in members if m["status"] == "queued"), None)  # what the ensemble waits for
    out["waiting_for"] = waiting(first_queued) if waiting is not None and first_queued is not None else None
    n = max(len(members), 1)
    out["progress"] = sum((m["progress"] or 0.0) for m in members) / n
    out["simulated_time"] = max([m["simulated_time"] or 0.0 for m in members], default=0.0)
    out["error"] = public_problem(next((m["error"] for m in members if m["status"] == "failed"), None))
    out["cancel_requested"] = any(m["cancel_requested"] for m in members)
    out["started_at"] = _iso(min([m["started_at"] for m in members if m["started_at"]], default=None))
    done = [m["finished_at"] for m in members if m["finished_at"]]
    out["finished_at"] = _iso(max(done)) if status in TERMINAL and done else None
    out["worker"] = None
    out["ensemble_members"] = [{"id": m["id"], "status": m["status"], "progress": m["progress"] or 0.0,
                                "residual_velocity": (m["result"] or {}).get("residual_velocity")
                                if m["status"] == "succeeded" else None} for m in members]
    out["result"] = row["result"] if status == "succeeded" else None
    base = f"/jobs/{row['id']}"
    out["links"] = {"self": base, "events": f"{base}/events", "cancel": f"{base}/cancel",
                    "members": [f"/jobs/{m['id']}" for m in members]}
    if status == "succeeded":
        out["links"]["residual_velocity"] = f"{base}/residual-velocity"
    return out


def view(store: Store, row: dict, with_scene: bool = True, waiting: Waiting | None = None) -> dict:
    """The JSON of any record: an ensemble reads its members from the store. waiting: the
    executor's waiting_for, or None (then `waiting_for` is null)."""
    if row.get("kind") in ("ensemble", "sweep"):
        row, members = group_of(store, row)
        if row["kind"] == "sweep":
            return sweep_view(row, members, waiting)[0]
        return ensemble_view(row, members, with_scene, waiting)
    return job_view(row, with_scene, waiting)


def group_of(store: Store, row: dict) -> tuple[dict, list]:
    """A group record (its end stored now if its members all ended and it was not yet) and its
    members; a refining sweep that added members instead of ending is read again, with them."""
    members = store.members(row["id"])
    if row["status"] not in TERMINAL and members and all(m["status"] in TERMINAL for m in members):
        row = _settled(store, row, members)
        if row["status"] not in TERMINAL:
            row = store.get(row["id"]) or row
            members = store.members(row["id"])
    return row, members


sweep_of = group_of  # the routes' name for a sweep


def _settled(store: Store, row: dict, members: list) -> dict:
    """A group whose members all ended but whose end is not stored (made by an older version, or
    its aggregate failed when its last member ended): stored now, once; a busy store does not fail
    the read (the aggregate is shown, and the next read stores it)."""
    try:
        stored = store.settle_group(row["id"])
    except sqlite3.Error:
        stored = None
    if stored is not None:
        return stored
    from ..jobs.groups import AGGREGATES
    from ..jobs.sweeps import refine_state

    status = group_status(counted(row, members))
    if status == "succeeded" and refine_state(row) is not None:
        return row  # a refining sweep may add members: shown running until its next round is stored
    out: dict[str, Any] = {**row, "status": status}
    if status == "succeeded":
        out["result"] = AGGREGATES[row["kind"]](row, members)
    return out


def _sweep_common(row: dict, members: list, waiting: Waiting | None) -> dict:
    from ..jobs.sweeps import plan_of, point_done, points_of, runs_left

    statuses = counted(row, members)  # once: status, progress and error all read it
    status = row["status"] if row["status"] in TERMINAL else group_status(statuses)
    if status == "succeeded" and row["status"] not in TERMINAL:
        status = "running"  # its end (or a refinement's next round) is not stored yet
    counts = {s: 0 for s in ("queued", "running", "succeeded", "failed", "cancelled")}
    for m in members:
        counts[m["status"]] = counts.get(m["status"], 0) + 1
    first_queued = next((m for m in members if m["status"] == "queued"), None)
    points = points_of(row, members)
    plan = plan_of(row)
    done = [m["finished_at"] for m in members if m["finished_at"]]
    base = f"/sweeps/{row['id']}"
    return {
        "id": row["id"], "kind": "sweep", "status": status,
        # over the runs it may take: a refinement's budget left counts, so progress never falls as
        # rounds are added; it rises to 1 when the refinement stops short of its budget
        "progress": work_done(members, statuses) / max(len(members) + runs_left(row), 1),
        "members": len(row.get("members") or []), "members_by_status": counts,
        "points": len(points), "points_done": sum(1 for _, _, ids, rs in points if point_done(ids, rs)),
        "plan": {"noses": plan.noses, "speeds": plan.speeds, "members_per_point": plan.members,
                 "link": plan.link, "speed_limit": plan.limit,
                 "refine_limit": plan.refine, "tolerance": plan.tolerance if plan.refine else None,
                 "budget": plan.budget if plan.refine else None},
        "preset": row["preset"], "label": row.get("label"),
        "error": public_problem(row["error"] if row["status"] in TERMINAL and row.get("error") else
                                first_problem(members, statuses)),
        "cancel_requested": any(m["cancel_requested"] for m in members),
        "waiting_for": waiting(first_queued) if waiting is not None and first_queued is not None else None,
        "engine_version": row["engine_version"], "created_at": _iso(row["created_at"]),
        "started_at": _iso(min([m["started_at"] for m in members if m["started_at"]], default=None)),
        "finished_at": _iso(max(done)) if status in TERMINAL and done else None,
        "updated_at": _iso(row["updated_at"]),
        "links": {"self": base, "cancel": f"{base}/cancel", "curve_png": f"{base}/curve.png",
                  "curve_svg": f"{base}/curve.svg", "curve_csv": f"{base}/curve.csv"},
        "_points": points,
    }


def sweep_summary(row: dict, members: list, waiting: Waiting | None = None) -> dict:
    """A sweep in a listing: status, progress and plan, no curve (GET /sweeps/{id} has it)."""
    out = _sweep_common(row, members, waiting)
    out.pop("_points")
    return out


def point_status(row: dict, ids: list, rows: list) -> str:
    """A sweep point's status: `no_shot` once its members ended with none succeeded and every one
    stopped by a guard (tested, no shot: failed_runs), else its members' status as the sweep counts
    them (a guard-stopped member among running ones: the point runs on)."""
    from ..jobs.sweeps import no_shot, point_done

    if not rows:
        return "queued"
    if point_done(ids, rows) and all(no_shot(r) for r in rows):
        return "no_shot"
    return group_status(counted(row, rows))


def sweep_view(row: dict, members: list, waiting: Waiting | None = None) -> tuple[dict, dict, bool]:
    """(the sweep's JSON, its curve document, final). The document (engine.sweep.document: per nose
    the curve, bracket, V50, Recht-Ipson fit, absorbed energy) is the aggregate stored when the
    last member ended (final), else computed now from the points whose members all succeeded
    (partial while members run; what is left of a cancelled or failed sweep)."""
    from ..jobs.sweeps import sweep_document

    out = _sweep_common(row, members, waiting)
    points = out.pop("_points")
    final = out["status"] == "succeeded" and row["status"] == "succeeded" and row["result"] is not None
    doc = row["result"] if final else sweep_document(row, members)
    out["final"] = final
    contract = {k: out.pop(k) for k in ("id", "kind", "status", "progress")}
    out = {**contract, **doc, **out}
    out["point_jobs"] = [{"nose": nose, "impact_velocity": v, "jobs": ids, "status": point_status(row, ids, rows)}
                         for nose, v, ids, rows in points]
    out["links"]["members"] = [f"/jobs/{i}" for i in (row.get("members") or [])]
    return out, doc, final
