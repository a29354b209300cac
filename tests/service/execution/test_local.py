"""A real `pdimpact serve` (uvicorn on 127.0.0.1, a free port) with real worker processes, driven
with httpx: the README's curl flow, cancelling a running job, SIGKILL of a worker mid-job, and
restarting the service mid-queue (gracefully and by a crash) with every job finishing once."""
from __future__ import annotations

import os
import signal
import sqlite3

from svc_helpers import JOB_S, long_job, tiny, wait_progress, wait_status, wait_until


def submit(client, body) -> str:
    r = client.post("/jobs", json=body)
    assert r.status_code == 202, r.text
    return r.json()["id"]


def succeeded_once(server, job_ids) -> None:
    """Every job succeeded, with exactly one success in the store's audit trail, and no claim
    while another claim of the same job was still open (no job ran twice at once)."""
    for jid in job_ids:
        job = server.client.get(f"/jobs/{jid}").json()
        assert job["status"] == "succeeded", job
        kinds = server.events(jid)
        assert kinds.count("succeeded") == 1, kinds
        open_claims = 0
        for k in kinds:
            open_claims += {"claimed": 1, "released": -1, "requeued": -1, "succeeded": -1}.get(k, 0)
            assert 0 <= open_claims <= 1, kinds


def test_curl_flow_and_cancel_a_running_job(live):
    server = live(workers=2, env={"PDIMPACT_WORKER_NICE": "3"})
    c = server.client
    jid = submit(c, {"nose": "conical", "impact_velocity": 150, "preset": "tiny"})
    wait_status(c, jid, ("succeeded",))
    text = c.get(f"/jobs/{jid}/residual-velocity", headers={"Accept": "text/plain"}).text
    assert text.endswith("\n") and 0 < float(text) < 150
    running = submit(c, long_job(149.0))
    wait_progress(c, running, 0.02)
    r = c.post(f"/jobs/{running}/cancel")
    assert r.status_code == 202
    job = wait_status(c, running, ("cancelled", "succeeded", "failed"), timeout=60)
    assert job["status"] == "cancelled" and job["progress"] < 0.45
    assert server.events(running)[-1] == "cancelled"
    health = c.get("/health").json()
    assert health["queue"]["running"] == 0
    # PDIMPACT_WORKER_NICE (default 0) puts the workers that much below the web process's priority
    web_nice = os.getpriority(os.PRIO_PROCESS, server.proc.pid)
    nices = [os.getpriority(os.PRIO_PROCESS, p["pid"]) for p in health["workers"]["processes"]]
    assert len(nices) == 2 and all(n == min(19, web_nice + 3) for n in nices), (web_nice, nices)


def test_sigkill_of_a_worker_mid_job_is_recovered(live):
    server = live(workers=1)
    c = server.client
    jid = submit(c, long_job(148.0))
    job = wait_progress(c, jid, 0.02)
    pid = int(job["worker"].rsplit(":", 1)[1])  # worker ids are instance:index:pid
    assert pid in server.worker_pids()
    os.kill(pid, signal.SIGKILL)
    wait_until(lambda: pid not in server.worker_pids() and server.worker_pids(), 60, "a replacement worker")
    job = wait_status(c, jid, ("succeeded", "failed"), timeout=JOB_S)
    assert job["status"] == "succeeded" and job["attempts"] == 2, job
    kinds = server.events(jid)
    assert kinds.count("claimed") == 2 and kinds.count("requeued") == 1
    with sqlite3.connect(server.data / "jobs.sqlite") as db:
        detail = db.execute("SELECT detail FROM events WHERE job_id = ? AND kind = 'requeued'", [jid]).fetchone()
    assert detail[0] == "worker process died"
    succeeded_once(server, [jid])


def test_graceful_restart_mid_queue_finishes_every_job_once(live, tmp_path):
    first = live(workers=1)
    ids = [submit(first.client, long_job(147.0))] + [submit(first.client, tiny("blunt", v)) for v in (171, 172, 173)]
    wait_progress(first.client, ids[0], 0.02)
    assert first.stop(signal.SIGTERM) in (0, -signal.SIGTERM)  # uvicorn re-raises it after a clean shutdown
    with sqlite3.connect(first.data / "jobs.sqlite") as db:
        statuses = dict(db.execute("SELECT id, status FROM jobs").fetchall())
    assert set(statuses.values()) == {"queued"}, statuses  # the running one was put back, none lost
    second = live(workers=1, data=first.data)
    for jid in ids:
        wait_status(second.client, jid, ("succeeded",), timeout=JOB_S)
    succeeded_once(second, ids)
    assert "released" in second.events(ids[0])
    assert second.client.get(f"/jobs/{ids[0]}").json()["attempts"] == 1  # a release is not a failure


def test_crash_restart_mid_queue_finishes_every_job_once(live):
    first = live(workers=1)
    ids = [submit(first.client, long_job(146.0))] + [submit(first.client, tiny("hemispherical", v))
                                                     for v in (181, 182)]
    wait_progress(first.client, ids[0], 0.02)
    orphans = first.worker_pids()
    first.stop(signal.SIGKILL)  # the service dies; its worker is told (service.lifeline) and stops
    wait_until(lambda: not any(_alive(p) for p in orphans), 30, "the orphaned worker to exit")
    second = live(workers=1, data=first.data)
    for jid in ids:
        wait_status(second.client, jid, ("succeeded",), timeout=JOB_S)
    succeeded_once(second, ids)
    # the worker released its job as at a shutdown (not the job's fault: not counted); had it
    # died first, the new instance would have requeued it, counted
    job = second.client.get(f"/jobs/{ids[0]}").json()
    events = second.events(ids[0])
    assert events.count("claimed") == 2 and ("released" in events) != ("requeued" in events), events
    assert job["attempts"] == (1 if "released" in events else 2), (job, events)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers kill(0): look at its state
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False
