"""Faults against a real `pdimpact serve` on 127.0.0.1 (uvicorn, worker processes, SQLite): a full
disk (a real 16 MiB tmpfs as the data folder; skipped where it cannot be mounted; more in
tests/service/test_hardening.py), a corrupt
result file, and a store held locked by another connection. No mocks."""
from __future__ import annotations

import os
import sqlite3
import time

from svc_helpers import assert_problem, causes, fill, tiny, wait_status, wait_until

BIG = {"numerics": {"snapshots": 10}}  # ~3 MB of HDF5 for a tiny plate (whole plate too): room to fill around it
MIN_FREE = 256 * 1024


def submit(client, body) -> dict:
    r = client.post("/jobs", json=body)
    assert r.status_code == 202, r.text
    return r.json()


def result_path(server, job_id: str) -> str:
    with sqlite3.connect(server.data / "jobs.sqlite") as conn:
        return conn.execute("SELECT result_path FROM jobs WHERE id = ?", [job_id]).fetchone()[0]




def test_full_disk_keeps_the_job_queued_refuses_posts_and_recovers(small_disk, live):
    # live after small_disk: the server stops before the tmpfs is unmounted
    server = live(workers=1, data=small_disk, env={"PDIMPACT_MIN_FREE_BYTES": str(MIN_FREE)})
    c = server.client
    first = wait_status(c, submit(c, tiny("conical", 140.0, **BIG))["id"], ("succeeded", "failed"))
    assert first["status"] == "succeeded", first
    h5_size = os.path.getsize(result_path(server, first["id"]))
    assert h5_size > 4 * MIN_FREE, h5_size

    # room for the database, not for the result file: the job is accepted and waits, unclaimed
    # (it would run only to find no room: issue 21), saying why
    filler = fill(small_disk, leave=h5_size // 2)
    job = submit(c, tiny("conical", 139.0, **BIG))
    wait_until(lambda: "no-room-for-results" in causes(c), 10, "/health to report no room for results")
    job = c.get(f"/jobs/{job['id']}").json()
    assert job["status"] == "queued" and "its result needs about" in job["waiting_for"], job
    assert c.get("/health").json()["queue"]["running"] == 0

    # below the minimum: /health degraded, POST 507 with Retry-After, the rest still answers
    filler2 = fill(small_disk, leave=MIN_FREE // 4)
    wait_until(lambda: "low-disk" in causes(c), 10, "/health to report low disk")
    health = c.get("/health").json()
    assert health["status"] == "degraded" and health["disk"]["free_bytes"] < MIN_FREE, health
    r = c.post("/jobs", json=tiny("conical", 138.0))
    body = assert_problem(r, 507)
    assert body["type"].endswith(":insufficient-storage") and int(r.headers["retry-after"]) > 0
    assert c.get(f"/jobs/{first['id']}").status_code == 200
    assert c.get(f"/jobs/{first['id']}/velocity").status_code == 200
    assert c.delete(f"/jobs/{first['id']}").status_code in (204, 503)  # never a 500

    # space comes back: accepted again, the waiting job and a new one run once each; the pool never stopped
    filler.unlink()
    filler2.unlink()
    wait_until(lambda: not {"low-disk", "no-room-for-results"} & causes(c), 10, "/health to recover")
    again = wait_status(c, submit(c, tiny("conical", 138.0))["id"], ("succeeded", "failed"))
    assert again["status"] == "succeeded", again
    job = wait_status(c, job["id"], ("succeeded", "failed"))
    assert job["status"] == "succeeded" and job["attempts"] == 1, job
    workers = c.get("/health").json()["workers"]
    assert workers["state"] == "running" and workers["supervisor_alive"], workers
    assert all(p["alive"] for p in workers["processes"]), workers


CORRUPT_ROUTES = ("velocity", "velocity.png", "snapshots", "snapshots/0.png", "residual-velocity",
                  "result.h5", "result.xdmf")


def test_corrupt_result_is_refused_and_its_scene_runs_afresh(live):
    server = live(workers=1)
    c = server.client
    scene = tiny("conical", 137.0)
    done = wait_status(c, submit(c, scene)["id"], ("succeeded", "failed"))
    assert done["status"] == "succeeded", done
    jid, path = done["id"], result_path(server, done["id"])
    os.truncate(path, os.path.getsize(path) // 2)
    for route in CORRUPT_ROUTES:
        body = assert_problem(c.get(f"/jobs/{jid}/{route}"), 410)
        assert body["type"].endswith(":result-corrupt") and jid in body["detail"], (route, body)
    # the same scene again: not linked to the bad file, simulated afresh by a worker that lives
    pids = server.worker_pids()
    new = submit(c, scene)
    assert new["status"] == "queued" and not new["cached"], new
    new = wait_status(c, new["id"], ("succeeded", "failed"))
    assert new["status"] == "succeeded" and not new["cached"] and new["attempts"] == 1, new
    assert c.get(f"/jobs/{new['id']}/velocity").status_code == 200
    assert c.get(f"/jobs/{new['id']}/result.h5").status_code == 200
    assert server.worker_pids() == pids  # no worker was lost
    assert "result-corrupt" in server.events(jid)
    # a third submission shares the good new result, never the marked one
    third = submit(c, scene)
    assert third["status"] == "succeeded" and third["cached_from"] == new["id"], third


def test_same_size_damage_is_caught_by_the_checksum_on_download(live):
    server = live(workers=1)
    c = server.client
    done = wait_status(c, submit(c, tiny("conical", 136.0))["id"], ("succeeded", "failed"))
    assert done["status"] == "succeeded", done
    path = result_path(server, done["id"])
    size = os.path.getsize(path)
    with open(path, "r+b") as f:  # flip bytes in the last quarter, keeping the size
        f.seek(size * 3 // 4)
        chunk = f.read(64)
        f.seek(size * 3 // 4)
        f.write(bytes(b ^ 0xFF for b in chunk))
    r = c.get(f"/jobs/{done['id']}/result.h5")
    assert_problem(r, 410)
    assert r.json()["type"].endswith(":result-corrupt")


def test_locked_store_answers_503_or_succeeds_and_recovers(live):
    server = live(workers=1, env={"PDIMPACT_BUSY_TIMEOUT_S": "1"})
    c = server.client
    done = wait_status(c, submit(c, tiny("conical", 135.0))["id"], ("succeeded", "failed"))
    assert done["status"] == "succeeded", done
    # a job a vanished instance left running, its lease about to run out: the supervisor must
    # requeue it while the store is locked, fail, survive and do it once the lock is gone
    with sqlite3.connect(server.data / "jobs.sqlite") as conn:
        conn.execute(
            "INSERT INTO jobs (id, status, progress, simulated_time, end_time, scene, scene_hash, engine_version, "
            "preset, cached, attempts, worker, worker_pid, lease_until, cancel_requested, created_at, updated_at) "
            "SELECT ?, 'running', 0, 0, end_time, scene, scene_hash, engine_version, preset, 0, 1, "
            "'deadbeef:0:1', ?, ?, 0, ?, ? FROM jobs WHERE id = ?",
            ["0123456789abcdef", os.getpid(), time.time() + 1.5, time.time(), time.time(), done["id"]])
    lock = sqlite3.connect(server.data / "jobs.sqlite", isolation_level=None, timeout=30)
    lock.execute("BEGIN EXCLUSIVE")
    t_end = time.monotonic() + 4.0
    answers = []
    try:
        while time.monotonic() < t_end:
            for r in (c.get(f"/jobs/{done['id']}"), c.get("/jobs"), c.post("/jobs", json=tiny("conical", 134.0)),
                      c.delete(f"/jobs/{done['id']}"), c.get("/health")):
                answers.append(r)
                assert r.status_code in (200, 202, 204, 503), (r.request.method, r.request.url, r.text)
                if r.status_code == 503:
                    body = assert_problem(r, 503)
                    assert body["type"].endswith(":store-unavailable") and int(r.headers["retry-after"]) > 0
        degraded = c.get("/health").json()
    finally:
        lock.execute("ROLLBACK")
        lock.close()
    assert any(r.status_code == 503 for r in answers)  # writes waited 1 s, then were refused
    assert not any(r.request.method == "POST" and r.status_code == 202 for r in answers)
    assert degraded["status"] == "degraded", degraded
    assert {"store-errors", "supervisor-errors"} & {x["cause"] for x in degraded["causes"]}, degraded
    # released: writes work again, the orphan is put back and finishes, the pool still supervises
    new = submit(c, tiny("conical", 134.0))
    assert wait_status(c, new["id"], ("succeeded", "failed"))["status"] == "succeeded"
    orphan = wait_status(c, "0123456789abcdef", ("succeeded", "failed"))
    assert orphan["status"] == "succeeded", orphan
    assert "requeued" in server.events("0123456789abcdef")
    assert c.delete(f"/jobs/{done['id']}").status_code == 204
    workers = c.get("/health").json()["workers"]
    assert workers["state"] == "running" and workers["supervisor_alive"], workers
    pid = server.worker_pids()[0]
    os.kill(pid, 9)
    wait_until(lambda: server.worker_pids() and pid not in server.worker_pids(), 60, "a respawned worker")
