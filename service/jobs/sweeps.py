"""Sweeps: a group (kind 'sweep') whose members are the runs of a ballistic sweep, one or an
ensemble of lattice registrations per nose and speed, nose by nose and speed by speed in the
order of its plan. The plan (noses, speeds, members per point, the V50 link, the fastest speed
the scene allows, and for a refining sweep its tolerance and budget) is the record's
`request["plan"]`; its base scene is the record's `scene`.

A refining sweep (`refine` in the plan) grows: when its last member ends and all succeeded, the
engine's next_speeds (what `pdimpact sweep --refine-limit` asks) proposes speeds inside each
nose's bracket, and `grow` gives their member jobs, which service.jobs.groups inserts in that
same transaction, appended to the record's members; the rounds so far and the budget left are
`request["refinement"]`. Once nothing is proposed (the tolerance met, no speed left, the budget
spent) the group ends as any other, its aggregate holding the refinement record.

The sweep's document (engine.sweep.document: per nose the curve, bracket, V50, Recht-Ipson fit,
energy, refinement) comes from the summaries of the points whose members all ended, so the CLI
and the service give the same numbers: partial while members run, stored once as the group's
aggregate when the last member ends (service.jobs.groups). A member an engine guard stopped
(problem `simulation-stopped`) is no shot, as in `pdimpact sweep`: the sweep goes on and its
document lists it in `failed_runs`; any other failure fails the sweep.
"""
from __future__ import annotations

from typing import Any

KIND = "sweep"
STOPPED_EARLY = {"cancelled": "the sweep was cancelled", "failed": "a member failed"}
GUARD_STOPPED = "simulation-stopped"  # the problem of a run an engine guard stopped (results.recording)


def no_shot(row: dict) -> bool:
    """A member an engine guard stopped: it ended, but it is no shot of V50 and no point of the
    curve (engine.sweep.run_sweep's failed runs); its sweep goes on."""
    err = row.get("error") or {}
    return row["status"] == "failed" and str(err.get("type", "")).endswith(":" + GUARD_STOPPED)


def plan_of(group: dict):
    """The engine's Plan of a sweep record (engine.sweep.Plan; its speed limit as checked when
    the sweep was submitted)."""
    from engine.scene import Scene
    from engine.sweep import Plan

    p = group["request"]["plan"]
    refine = p.get("refine")
    plan = Plan(base=Scene.model_validate(group["scene"]), noses=list(p["noses"]), speeds=[float(v) for v in p["speeds"]],
                members=int(p["members_per_point"]), link=p.get("link", "probit"), refine=refine is not None)
    if refine is not None:
        plan.tolerance, plan.budget = float(refine["tolerance"]), int(refine["budget"])
    plan.limit = float(p["speed_limit"])
    return plan


def refine_state(group: dict) -> dict | None:
    """A refining sweep's rounds so far ([[nose, speed m/s], ...] each) and runs left of its
    budget; None for a sweep that does not refine."""
    return (group.get("request") or {}).get("refinement")


def runs_left(group: dict) -> int:
    """Member runs a sweep may still add (its refinement's budget left; 0 once it ended)."""
    from .database import TERMINAL

    state = refine_state(group)
    return 0 if state is None or group["status"] in TERMINAL else int(state["budget_left"])


def _point_keys(group: dict) -> list[tuple[str, float]]:
    """(nose, speed) of every point in member order: the plan's grid, then each round's points."""
    p = group["request"]["plan"]
    keys = [(nose, float(v)) for nose in p["noses"] for v in p["speeds"]]
    for rnd in (refine_state(group) or {}).get("rounds", []):
        keys += [(nose, float(v)) for nose, v in rnd]
    return keys


def points_of(group: dict, members: list[dict]) -> list[tuple[str, float, list[str], list[dict]]]:
    """(nose, speed, member ids, member rows found) per point, in member order."""
    m = int(group["request"]["plan"]["members_per_point"])
    ids = group.get("members") or []
    rows = {r["id"]: r for r in members}
    out = []
    for k, (nose, v) in enumerate(_point_keys(group)):
        mine = ids[k * m:(k + 1) * m]
        out.append((nose, v, mine, [rows[i] for i in mine if i in rows]))
    return out


def point_done(ids: list[str], rows: list[dict]) -> bool:
    """A point is tested once every one of its members succeeded or was stopped by a guard (no shot)."""
    return bool(ids) and len(rows) == len(ids) and all(
        (r["status"] == "succeeded" and r["result"]) or no_shot(r) for r in rows)


def _summaries(group: dict, members: list[dict]) -> dict[tuple[str, float], list[dict]]:
    """The summaries of the succeeded members of each tested point (empty where a guard stopped
    every one: the speed was tried, as run_sweep keeps it)."""
    return {(nose, v): [r["result"] for r in rows if r["status"] == "succeeded"]
            for nose, v, ids, rows in points_of(group, members) if point_done(ids, rows)}


def failed_runs(group: dict, members: list[dict]) -> list[dict[str, Any]]:
    """The members a guard stopped, as run_sweep lists them: nose, impact_velocity (m/s),
    registration (of dx), error (the guard's message)."""
    return [{"nose": nose, "impact_velocity": v, "registration": list(r["scene"]["numerics"]["registration"]),
             "error": (r["error"] or {}).get("detail", "")}
            for nose, v, _, rows in points_of(group, members) for r in rows if no_shot(r)]


def _by_nose(points: list) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for nose, v in points:
        out.setdefault(nose, []).append(float(v))
    return out


def refinement_of(group: dict, plan, summaries: dict) -> dict[str, list[dict[str, Any]]]:
    """Each nose's refinement record (engine.sweep.record_round) over the rounds whose points all
    finished, each with V50 as it stood once that round ran (as the CLI records it)."""
    from engine.sweep import record_round

    out: dict[str, list[dict[str, Any]]] = {n: [] for n in plan.noses}
    known = {(n, v) for n in plan.noses for v in plan.speeds}
    for rnd in (refine_state(group) or {}).get("rounds", []):
        keys = {(n, float(v)) for n, v in rnd}
        if not keys <= set(summaries):
            break  # this round still runs (or did not finish)
        known |= keys
        record_round(plan, {k: s for k, s in summaries.items() if k in known}, _by_nose(rnd), out)
    return out


def next_round(group: dict, members: list[dict]) -> tuple[dict[str, list[float]], str]:
    """engine.sweep.next_speeds on a refining sweep's finished points and budget left."""
    from engine.sweep import next_speeds

    state = refine_state(group)
    assert state is not None  # asked of refining sweeps only
    return next_speeds(plan_of(group), _summaries(group, members), int(state["budget_left"]))


def _new_member(group: dict, scene, need_bytes: int | None) -> dict:
    import engine

    from .ids import new_job_id

    return {"id": new_job_id(), "status": "queued", "scene": scene.model_dump(mode="json"),
            "scene_hash": scene.scene_hash(), "engine_version": engine.__version__, "preset": scene.preset,
            "end_time": scene.cap_time, "client": group.get("client"), "need_bytes": need_bytes}


def grow(group: dict, members: list[dict]) -> tuple[list[dict], dict] | None:
    """A refining sweep whose members all succeeded (or were no shots): (the next round's member records, the
    record's new request), or None when the refinement stops (or the sweep does not refine).
    Each new point's members are the plan's member scenes, as at submission; the space a result
    needs is its nose's first point's (the same lattice and snapshots: only the speed differs)."""
    state = refine_state(group)
    if state is None:
        return None
    todo, _ = next_round(group, members)
    if not todo:
        return None
    plan = plan_of(group)
    m, rows = plan.members, {r["id"]: r for r in members}
    ids = group.get("members") or []
    records, points = [], []
    for nose, speeds in todo.items():
        base = plan.noses.index(nose) * len(plan.speeds) * m  # the nose's first point's members
        for v in speeds:
            points.append([nose, v])
            for j, sc in enumerate(plan.member_scenes(nose, v)):
                records.append(_new_member(group, sc, (rows.get(ids[base + j]) or {}).get("need_bytes")))
    left = int(state["budget_left"]) - len(records)
    request = {**group["request"], "refinement": {"budget_left": left, "rounds": [*state["rounds"], points]}}
    return records, request


def sweep_document(group: dict, members: list[dict], stopped: str | None = None) -> dict[str, Any]:
    """The sweep's document (engine.sweep.document) from the members that succeeded, with those a
    guard stopped as its failed_runs. A refining
    sweep's `refinement_stopped` is `stopped` (why it ended), else why it ended early (cancelled,
    failed), else null while it refines."""
    from engine.sweep import document

    plan = plan_of(group)
    summaries = _summaries(group, members)
    ran = [m for m in members if m["status"] == "succeeded"]
    started = [m["started_at"] for m in ran if m["started_at"]]
    finished = [m["finished_at"] for m in ran if m["finished_at"]]
    wall = max(finished) - min(started) if started and finished else 0.0
    state = refine_state(group)
    failed = failed_runs(group, members)
    runs = len(ran) + len(failed)  # as run_sweep counts: a guard-stopped run ran
    if state is None:
        return document(plan, summaries, runs, max(wall, 0.0), failed=failed)
    why = stopped or STOPPED_EARLY.get(group["status"])
    if group["status"] == "failed" and members and all(no_shot(m) for m in members):
        why = next_round(group, members)[1] or why  # a guard stopped every run: why, as the CLI says (GUARDED)
    return document(plan, summaries, runs, max(wall, 0.0), refinement_of(group, plan, summaries),
                    int(state["budget_left"]), why, failed)


def final_document(group: dict, members: list[dict]) -> dict[str, Any]:
    """The aggregate of a sweep whose members all succeeded and that adds none: a refining one
    says why its refinement stopped (next_speeds' reason)."""
    stopped = next_round(group, members)[1] if refine_state(group) is not None else None
    return sweep_document(group, members, stopped)
