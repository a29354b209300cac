"""The SQLite queue on its own (real files, real processes): atomic claims, leases, requeue and
give-up after N attempts, ownership checks, release, idempotency keys, duplicate scenes."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from svc_helpers import ROOT

from service.jobs.ids import new_job_id
from service.jobs.store import Store


def make_job(store: Store, scene_hash: str = None, key: str = None) -> str:
    jid = new_job_id()
    store.insert({"id": jid, "status": "queued", "scene": {"x": 1}, "scene_hash": scene_hash or jid,
                  "engine_version": "test", "idempotency_key": key})
    return jid


@pytest.fixture
def store(tmp_path):
    return Store(tmp_path / "jobs.sqlite").init()


def test_wal_and_busy_timeout(store):
    assert store.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert store.db.execute("PRAGMA busy_timeout").fetchone()[0] >= 1000


CLAIMER = """
import json, sys
from service.jobs.store import Store
s = Store(sys.argv[1])
got = []
while True:
    job = s.claim(sys.argv[2], 0, 60.0)
    if job is None:
        break
    got.append(job["id"])
print(json.dumps(got))
"""


def test_claims_are_atomic_across_processes(store):
    ids = {make_job(store) for _ in range(60)}
    procs = [subprocess.Popen([sys.executable, "-c", CLAIMER, str(store.path), f"w{i}"], cwd=ROOT,
                              stdout=subprocess.PIPE, text=True) for i in range(4)]
    claimed = [json.loads(p.communicate(timeout=120)[0]) for p in procs]
    flat = [j for c in claimed for j in c]
    assert sorted(flat) == sorted(ids)  # every job once, none twice
    assert store.counts()["running"] == 60
    for jid in ids:
        assert [e["kind"] for e in store.events(jid)] == ["submitted", "claimed"]


def test_expired_lease_is_requeued_then_failed_after_max_attempts(store):
    jid = make_job(store)
    unknown = lambda job: None  # noqa: E731  (owner unknown: only the lease counts)
    job = store.claim("w1", 0, lease_s=0.2)
    assert job["id"] == jid and job["attempts"] == 1
    assert store.reap(unknown, max_attempts=2) == []  # lease still valid
    time.sleep(0.3)
    assert store.reap(unknown, max_attempts=2) == [(jid, "queued")]
    # the old worker's writes are refused now
    assert store.heartbeat(jid, "w1", 10.0, 0.5, 1e-5) == (False, False)
    assert store.succeed(jid, "w1", {"simulated_time": 1.0}, "/nowhere.h5") is False
    job = store.claim("w2", 0, lease_s=0.2)
    assert job["id"] == jid and job["attempts"] == 2 and job["progress"] == 0
    time.sleep(0.3)
    assert store.reap(unknown, max_attempts=2) == [(jid, "failed")]
    job = store.get(jid)
    assert job["status"] == "failed" and job["error"]["type"].endswith("worker-lost")
    assert "2 times" in job["error"]["detail"] and "lease expired" in job["error"]["detail"]
    kinds = [e["kind"] for e in store.events(jid)]
    assert kinds == ["submitted", "claimed", "requeued", "claimed", "failed"]


def test_dead_owner_is_requeued_at_once_and_live_owner_is_left_alone(store):
    a, b = make_job(store), make_job(store)
    store.claim("dead", 0, 60.0)
    store.claim("alive", 0, 60.0)
    out = store.reap(lambda job: job["worker"] == "alive", max_attempts=3)
    assert out == [(a, "queued")] and store.get(b)["status"] == "running"


def test_heartbeat_renews_and_reports_cancel(store):
    jid = make_job(store)
    store.claim("w", 0, 1.0)
    before = store.get(jid)["lease_until"]
    assert store.heartbeat(jid, "w", 30.0, 0.25, 2e-5) == (True, False)
    job = store.get(jid)
    assert job["lease_until"] > before + 20 and job["progress"] == 0.25 and job["simulated_time"] == 2e-5
    assert store.request_cancel(jid)["status"] == "running"
    assert store.heartbeat(jid, "w", 30.0) == (True, True)
    assert store.cancelled(jid, "w") and store.get(jid)["status"] == "cancelled"


def test_release_puts_back_without_counting_the_attempt(store):
    jid = make_job(store)
    store.claim("w", 0, 60.0)
    assert store.release(jid, "w")
    job = store.get(jid)
    assert job["status"] == "queued" and job["attempts"] == 0 and job["worker"] is None
    assert store.release(jid, "w") is False


def test_a_scene_running_elsewhere_is_not_claimed_twice(store):
    a = make_job(store, scene_hash="same")
    b = make_job(store, scene_hash="same")
    c = make_job(store, scene_hash="other")
    assert store.claim("w1", 0, 60.0)["id"] == a
    assert store.claim("w2", 0, 60.0)["id"] == c  # b waits for a's result
    assert store.claim("w3", 0, 60.0) is None
    store.succeed(a, "w1", {"simulated_time": 1e-4}, "/r.h5")
    assert store.claim("w3", 0, 60.0)["id"] == b
    assert store.find_succeeded("same", "test")["id"] == a
    assert store.find_succeeded("same", "other-engine") is None  # never across engine versions


def test_idempotency_key_is_unique(store):
    a = make_job(store, key="k1")
    jid = new_job_id()
    job, created = store.insert({"id": jid, "status": "queued", "scene": {}, "scene_hash": "h",
                                 "engine_version": "test", "idempotency_key": "k1"})
    assert created is False and job["id"] == a and store.get(jid) is None


def test_delete_only_finished_jobs(store):
    jid = make_job(store)
    assert store.delete(jid) is None
    store.request_cancel(jid)
    assert store.delete(jid)["id"] == jid and store.get(jid) is None


def test_a_dead_owner_past_its_lease_is_said_to_have_hung(store):
    # the supervisor kills a worker that holds a job past its lease: the requeue says so, not only "died"
    jid = make_job(store)
    store.claim("hung", 0, lease_s=0.2)
    time.sleep(0.3)
    assert store.reap(lambda job: False, max_attempts=3) == [(jid, "queued")]
    (detail,) = [e["detail"] for e in store.events(jid) if e["kind"] == "requeued"]
    assert detail.startswith("worker process died after its lease expired"), detail
