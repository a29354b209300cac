"""Sweeps: a group (kind 'sweep') whose members are the runs of a ballistic sweep, one or an
ensemble of lattice registrations per nose and speed, nose by nose and speed by speed in the
order of its plan. The plan (noses, speeds, members per point, the V50 link, the fastest speed
the scene allows) is the record's `request["plan"]`; its base scene is the record's `scene`.

The sweep's document (engine.sweep.document: per nose the curve, bracket, V50, Recht-Ipson fit,
energy) comes from the summaries of the points whose members all succeeded, so the CLI and the
service give the same numbers: partial while members run, stored once as the group's aggregate
when the last member ends (service.jobs.groups).
"""
from __future__ import annotations

from typing import Any

KIND = "sweep"


def plan_of(group: dict):
    """The engine's Plan of a sweep record (engine.sweep.Plan; its speed limit as checked when
    the sweep was submitted)."""
    from engine.scene import Scene
    from engine.sweep import Plan

    p = group["request"]["plan"]
    plan = Plan(base=Scene.model_validate(group["scene"]), noses=list(p["noses"]), speeds=[float(v) for v in p["speeds"]],
                members=int(p["members_per_point"]), link=p.get("link", "probit"))
    plan.limit = float(p["speed_limit"])
    return plan


def points_of(group: dict, members: list[dict]) -> list[tuple[str, float, list[str], list[dict]]]:
    """(nose, speed, member ids, member rows found) per point of the plan, in its order."""
    p = group["request"]["plan"]
    m = int(p["members_per_point"])
    ids = group.get("members") or []
    rows = {r["id"]: r for r in members}
    out = []
    k = 0
    for nose in p["noses"]:
        for v in p["speeds"]:
            mine = ids[k * m:(k + 1) * m]
            out.append((nose, float(v), mine, [rows[i] for i in mine if i in rows]))
            k += 1
    return out


def point_done(ids: list[str], rows: list[dict]) -> bool:
    """A point is on the curve once every one of its members succeeded."""
    return bool(ids) and len(rows) == len(ids) and all(r["status"] == "succeeded" and r["result"] for r in rows)


def sweep_document(group: dict, members: list[dict]) -> dict[str, Any]:
    """The sweep's document (engine.sweep.document) from the members that succeeded."""
    from engine.sweep import document

    plan = plan_of(group)
    summaries = {(nose, v): [r["result"] for r in rows]
                 for nose, v, ids, rows in points_of(group, members) if point_done(ids, rows)}
    ran = [m for m in members if m["status"] == "succeeded"]
    started = [m["started_at"] for m in ran if m["started_at"]]
    finished = [m["finished_at"] for m in ran if m["finished_at"]]
    wall = max(finished) - min(started) if started and finished else 0.0
    return document(plan, summaries, len(ran), max(wall, 0.0))
