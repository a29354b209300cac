"""Groups on the store alone (real SQLite): a group's end is stored on its parent by the write that
ends its last member, once; its status follows the members' while they run."""
from __future__ import annotations

import pytest

from service.jobs.groups import group_status
from service.jobs.ids import new_job_id
from service.jobs.store import Store


@pytest.fixture
def store(tmp_path):
    return Store(tmp_path / "jobs.sqlite").init()


def make_group(store: Store, n: int = 2) -> tuple[str, list[str]]:
    gid, members = new_job_id(), [new_job_id() for _ in range(n)]
    store.insert({"id": gid, "kind": "ensemble", "scene": {"x": 1}, "scene_hash": f"{gid}-x{n}",
                  "engine_version": "test", "members": members},
                 [{"id": m, "scene": {"x": 1}, "scene_hash": m, "engine_version": "test"} for m in members])
    return gid, members


def test_the_last_member_to_end_stores_the_group_end(store):
    gid, (a, b) = make_group(store)
    assert store.claim("w", 0, 60.0)["id"] == a
    store.request_cancel(b)  # queued: cancelled now; the group still runs
    assert store.get(gid)["status"] == "queued" and store.get(gid)["finished_at"] is None
    assert store.cancelled(a, "w")
    group = store.get(gid)
    assert group["status"] == "cancelled" and group["result"] is None
    assert group["finished_at"] == max(store.get(m)["finished_at"] for m in (a, b))
    assert [e["kind"] for e in store.events(gid)] == ["submitted", "cancelled"]
    assert store.settle_group(gid)["finished_at"] == group["finished_at"]  # an earlier end wins
    assert [e["kind"] for e in store.events(gid)] == ["submitted", "cancelled"]


def test_a_failed_member_fails_the_group_with_its_problem_once_all_ended(store):
    gid, (a, b) = make_group(store)
    problem = {"type": "tag:pdimpact,2025:simulation-error", "title": "Simulation failed", "status": 500}
    assert store.claim("w1", 0, 60.0)["id"] == a
    assert store.claim("w2", 0, 60.0)["id"] == b
    assert store.fail(a, "w1", problem)
    assert store.get(gid)["status"] == "queued"  # b still runs: the group is not ended yet
    assert group_status([store.get(m)["status"] for m in (a, b)]) == "failed"  # what a read shows meanwhile
    assert store.get(b)["cancel_requested"]  # a failed the ensemble: b is asked to stop
    assert store.requeue(b, "w2", "worker process died", max_attempts=1) == "cancelled"
    group = store.get(gid)
    assert group["status"] == "failed" and group["error"] == problem


def test_a_failed_member_cancels_the_rest_of_its_ensemble_not_of_its_sweep(store):
    # the ensemble's answer is given (failed): its queued members are cancelled at once, a running one
    # stops; they once ran on for nothing, and the ensemble could be neither cancelled nor deleted
    problem = {"type": "tag:pdimpact,2025:worker-lost", "title": "Worker lost", "status": 500}
    gid, (a, b, c) = make_group(store, 3)
    assert store.claim("w1", 0, 60.0)["id"] == a and store.claim("w2", 0, 60.0)["id"] == b
    assert store.fail(a, "w1", problem)
    assert store.get(c)["status"] == "cancelled" and store.get(b)["status"] == "running"
    assert store.get(b)["cancel_requested"]
    assert store.cancelled(b, "w2")
    group = store.get(gid)
    assert group["status"] == "failed" and group["error"] == problem
    assert store.delete(gid, group["members"]) is not None  # ended: it can go
    # a sweep's other points stand: its members run on
    sid, first = make_refining_sweep(store)
    assert store.claim("w1", 0, 60.0)["id"] == first[0]
    assert store.fail(first[0], "w1", problem)
    assert store.get(first[1])["status"] == "queued" and not store.get(first[1])["cancel_requested"]


def test_group_status_from_its_members():
    assert group_status(["queued", "queued"]) == "queued"
    assert group_status(["running", "queued"]) == "running"
    assert group_status(["succeeded", "queued"]) == "running"
    assert group_status(["succeeded", "succeeded"]) == "succeeded"
    assert group_status(["succeeded", "cancelled"]) == "cancelled"
    assert group_status(["failed", "running"]) == "failed"


def test_cancel_members_ends_a_group_in_one_write_and_sweeps_list_apart(store):
    gid, (a, b) = make_group(store)
    sid, members = new_job_id(), [new_job_id(), new_job_id()]
    store.insert({"id": sid, "kind": "sweep", "scene": {"x": 1}, "scene_hash": f"sweep-{sid}",
                  "engine_version": "test", "members": members},
                 [{"id": m, "scene": {"x": 1}, "scene_hash": m, "engine_version": "test"} for m in members])
    assert [r["id"] for r in store.list()[0]] == [gid]  # jobs and ensembles, no sweeps
    assert [r["id"] for r in store.list(sweeps=True)[0]] == [sid]
    running = store.claim("w", 0, 60.0)["id"]  # the ensemble's first member
    assert running == a
    store.cancel_members(gid)  # b queued: cancelled now; a running: flagged, the group not ended yet
    assert store.get(b)["status"] == "cancelled" and store.get(a)["cancel_requested"]
    assert store.get(gid)["status"] == "queued"
    assert store.cancelled(a, "w") and store.get(gid)["status"] == "cancelled"
    store.cancel_members(sid)  # both queued: the sweep's end is stored by the same write
    assert store.get(sid)["status"] == "cancelled" and store.get(sid)["result"] is None
    assert all(store.get(m)["status"] == "cancelled" for m in members)


# -- a refining sweep (service.jobs.sweeps): its next round is added by the write that ended the last member

def shot(nose: str, v: float) -> dict:
    """A member's summary (the keys engine.sweep.point reads): the synthetic plate stops below 47.3 m/s."""
    through = v > 47.3
    return {"nose": nose, "impact_velocity": v, "perforated": through, "decided": True,
            "outcome": "perforated" if through else "stopped", "residual_velocity": 0.5 * v if through else 0.0,
            "residual_velocity_uncertainty": 0.5 if through else None, "rebound_velocity": None,
            "failure": {"mode": "plug" if through else "none"}, "wall_time_s": 1.0, "warnings": []}


def make_refining_sweep(store: Store, budget: int = 2) -> tuple[str, list[str]]:
    from engine import preset
    from engine.sweep import Plan
    from service.intake.sweeps import plan_record

    plan = Plan(base=preset("tiny", nose="hemispherical", impact_velocity=150.0), noses=["hemispherical"],
                speeds=[30.0, 150.0], refine=True, tolerance=2.0, budget=budget)
    plan.check()
    sid = new_job_id()
    members = [{"id": new_job_id(), "scene": plan.scene("hemispherical", v).model_dump(mode="json"),
                "scene_hash": f"h{v}", "engine_version": "test", "need_bytes": 1000} for v in plan.speeds]
    store.insert({"id": sid, "kind": "sweep", "scene": plan.base.model_dump(mode="json"), "scene_hash": f"sweep-{sid}",
                  "engine_version": "test", "members": [m["id"] for m in members],
                  "request": {"plan": plan_record(plan), "refinement": {"budget_left": budget, "rounds": []}}},
                 members)
    return sid, [m["id"] for m in members]


def run_one(store: Store) -> str:
    """Claim and succeed the oldest queued job, as a worker would, with the synthetic plate's outcome."""
    job = store.claim("w", 0, 60.0)
    p = job["scene"]["projectile"]
    assert store.succeed(job["id"], "w", shot(p["nose"], p["impact_velocity"]), "/nowhere")
    return job["id"]


def test_a_refining_sweep_adds_its_rounds_once_and_ends_with_the_refinement(store):
    from engine.sweep import BUDGET_SPENT

    sid, first = make_refining_sweep(store)
    assert run_one(store) == first[0] and len(store.get(sid)["members"]) == 2  # a member still queued: no round
    assert run_one(store) == first[1]
    group = store.get(sid)
    assert group["status"] == "queued" and len(group["members"]) == 3  # round 1 was added by the last end
    added = store.get(group["members"][2])
    assert added["scene"]["projectile"]["impact_velocity"] == 90.0 and added["status"] == "queued"  # bisection
    assert added["need_bytes"] == 1000 and added["parent"] == sid and added["kind"] is None
    assert group["request"]["refinement"] == {"budget_left": 1, "rounds": [[["hemispherical", 90.0]]]}
    assert store.settle_group(sid) is None and len(store.get(sid)["members"]) == 3  # settled again: nothing added
    assert run_one(store) == added["id"]
    assert len(store.get(sid)["members"]) == 4  # round 2
    assert store.settle_group(sid) is None and len(store.get(sid)["members"]) == 4
    run_one(store)
    group = store.get(sid)
    assert group["status"] == "succeeded" and len(group["members"]) == 4 and group["progress"] == 1.0
    doc = group["result"]
    assert doc["refinement_stopped"] == BUDGET_SPENT and doc["refinement_budget_left"] == 0
    steps = doc["noses"]["hemispherical"]["refinement"]["added"]
    assert [e["added"] for e in steps] == [90.0, 60.0] and doc["runs"] == 4  # 47.3 < 90, then bisect 30..90
    # V50's interval once each ran: single shots bound it no tighter than their bracket (a side may stay open)
    for step, (below, above) in zip(steps, [(30.0, 90.0), (30.0, 60.0)]):
        lo, hi = step["interval"]
        assert (lo is None or lo <= below) and (hi is None or hi >= above), step
    assert steps[-1]["interval"] == doc["noses"]["hemispherical"]["ballistic_limit"]["interval"]
    assert [p["impact_velocity"] for p in doc["noses"]["hemispherical"]["curve"]] == [30.0, 60.0, 90.0, 150.0]
    assert store.settle_group(sid)["finished_at"] == group["finished_at"]  # an earlier end wins
    assert [e["kind"] for e in store.events(sid)].count("refined") == 2
    assert store.claim("w", 0, 60.0) is None


def test_cancel_and_delete_reach_the_members_a_refinement_added(store):
    sid, first = make_refining_sweep(store, budget=4)
    for m in first:  # the first round only: the added member stays queued
        job = store.claim("w", 0, 60.0)
        assert job["id"] == m
        p = job["scene"]["projectile"]
        store.succeed(m, "w", shot(p["nose"], p["impact_velocity"]), "/nowhere")
    added = store.get(sid)["members"][2:]
    assert len(added) == 1 and store.get(added[0])["status"] == "queued"
    assert store.delete(sid, first) is None  # a member added since the list was read still runs
    store.cancel_members(sid)
    assert store.get(added[0])["status"] == "cancelled" and store.get(sid)["status"] == "cancelled"
    assert store.delete(sid, store.get(sid)["members"]) is not None
    assert all(store.get(m) is None for m in first + added)


def test_a_sweep_member_a_guard_stopped_counts_as_done_any_other_failure_fails_it(store):
    from service.jobs.groups import counted, first_problem

    stopped = {"type": "tag:pdimpact,2025:simulation-stopped", "title": "Simulation stopped", "status": 422,
               "detail": "the energy balance error ..."}
    crashed = {"type": "tag:pdimpact,2025:simulation-error", "title": "Simulation failed", "status": 500}
    sweep = {"kind": "sweep"}
    members = [{"status": "succeeded"}, {"status": "failed", "error": stopped}]
    assert counted(sweep, members) == ["succeeded", "succeeded"] and first_problem(members, counted(sweep, members)) is None
    assert group_status(counted(sweep, members)) == "succeeded"
    members.append({"status": "failed", "error": crashed})
    assert counted(sweep, members)[2] == "failed" and first_problem(members, counted(sweep, members)) == crashed
    assert group_status(counted(sweep, members)) == "failed"
    # every member stopped so: nothing was measured, the sweep failed
    alone = [{"status": "failed", "error": stopped}] * 2
    assert counted(sweep, alone) == ["failed", "failed"] and first_problem(alone, counted(sweep, alone)) == stopped
    # an ensemble's member a guard stopped still fails it: its aggregate needs every member
    assert counted({"kind": "ensemble"}, members[:2]) == ["succeeded", "failed"]


def test_a_refining_sweep_whose_every_run_a_guard_stopped_fails_saying_why_as_the_cli_does(store):
    from engine.sweep import GUARDED
    from service.jobs.sweeps import sweep_document

    stopped = {"type": "tag:pdimpact,2025:simulation-stopped", "title": "Simulation stopped", "status": 422,
               "detail": "energy balance error 0.02 over numerics.max_energy_error = 0.01 at step 9 (t = 1 us): ..."}
    sid, first = make_refining_sweep(store)
    for m in first:
        assert store.claim("w", 0, 60.0)["id"] == m
        assert store.fail(m, "w", stopped)
    group = store.get(sid)
    assert group["status"] == "failed" and group["error"] == stopped and len(group["members"]) == 2  # nothing added
    doc = sweep_document(group, [store.get(m) for m in first])
    assert doc["refinement_stopped"] == GUARDED and len(doc["failed_runs"]) == 2  # it once said "a member failed"
