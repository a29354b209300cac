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
    assert store.requeue(b, "w2", "worker process died", max_attempts=1) == "failed"
    group = store.get(gid)
    assert group["status"] == "failed" and group["error"] == problem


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
