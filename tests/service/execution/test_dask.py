"""The Dask executor against a real cluster on 127.0.0.1: `dask scheduler` and two `dask worker`
processes (the venv's `dask` command, free ports), and a real `pdimpact serve` with
PDIMPACT_EXECUTOR=dask://127.0.0.1:PORT. The service starts before the scheduler, so the first
test sees it unreachable; the tests after it share the cluster, in this order: a sweep on both
workers, a refining sweep's added members, cancel of a running job, a worker killed mid-job, the
scheduler killed and restarted, and a graceful stop of the service mid-job.

Every wait is bounded; every process started here is killed (its whole process group) at the end.
"""
from __future__ import annotations

import hashlib
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest
from svc_helpers import JOB_S, ROOT, LiveServer, free_port, long_job, tiny, wait_progress, wait_status, wait_until

pytest.importorskip("distributed")
DASK = Path(sys.executable).with_name("dask")  # the command installed with distributed in this venv
START_S = 120.0  # a Dask worker's start and warm-up (Numba cache load; a cold cache compiles for ~60 s)


class Proc:
    """A `dask` subprocess in its own process group (a worker's nanny and worker die together)."""

    def __init__(self, args: list, log: Path, cwd: Path):
        cwd.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "PYTHONPATH": str(ROOT), "PDIMPACT_THREADS": "1"}  # 2 workers share 2 cores
        self.log = open(log, "ab")
        self.proc = subprocess.Popen([str(DASK), *args], cwd=cwd, env=env, stdout=self.log, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        if self.alive():
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(30)
        self.log.close()


class Cluster:
    """A scheduler on a reserved port and two workers with fixed ports (an address names its process)."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.port = free_port()
        self.worker_ports = [free_port(), free_port()]
        self.scheduler: Proc | None = None
        self.workers: dict = {}  # address -> Proc

    def address(self, port: int) -> str:
        return f"tcp://127.0.0.1:{port}"

    def start(self) -> Cluster:
        """Start what is not running (idempotent): the scheduler, then the workers."""
        if self.scheduler is None or not self.scheduler.alive():
            self.scheduler = Proc(["scheduler", "--host", "127.0.0.1", "--port", str(self.port), "--no-dashboard"],
                                  self.tmp / "scheduler.log", self.tmp / "scheduler")
        for i, wp in enumerate(self.worker_ports):
            addr = self.address(wp)
            if addr not in self.workers or not self.workers[addr].alive():
                self.workers[addr] = Proc(["worker", self.address(self.port), "--nworkers", "1", "--nthreads", "1",
                                           "--host", "127.0.0.1", "--worker-port", str(wp), "--no-dashboard",
                                           "--name", f"w{i}", "--local-directory", str(self.tmp / f"w{i}")],
                                          self.tmp / f"worker-{i}.log", self.tmp / f"w{i}")
        return self

    def stop(self) -> None:
        for p in [*self.workers.values(), self.scheduler]:
            if p is not None:
                p.kill()

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-1500:]}" for p in sorted(self.tmp.glob("*.log")))


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
    yield c
    c.stop()


@pytest.fixture(scope="module")
def svc(cluster, tmp_path_factory):
    """The service, started while nothing listens on the scheduler's port."""
    tmp = tmp_path_factory.mktemp("svc")
    s = LiveServer(tmp / "data", 0, tmp / "server.log", env={"PDIMPACT_EXECUTOR": f"dask://127.0.0.1:{cluster.port}"})
    s.start()
    yield s
    s.shutdown()


def medium_job(v: float) -> dict:
    """Half of long_job's steps (dt 1e-8 s): a few seconds on one thread, long enough to be hit mid-run."""
    return tiny("conical", v, numerics={"dt": 1e-8, "history_points": 1000})


def health(svc) -> dict:
    return svc.client.get("/health").json()


def ready_workers(svc, n: int, timeout: float = START_S) -> list:
    def ready():
        w = health(svc)["workers"]
        addrs = [p["address"] for p in w["processes"] if p["state"] == "ready"]
        return addrs if w["state"] == "running" and len(addrs) >= n else None
    return wait_until(ready, timeout, f"{n} ready Dask worker(s)", interval=0.3)


def ran_on(job: dict) -> str:
    """The Dask worker of a job's (last) claim: its worker id is dask-<instance>:<n>@<address>."""
    assert job["worker"].startswith("dask-") and "@" in job["worker"], job["worker"]
    return job["worker"].split("@", 1)[1]


def record(svc, job_id: str) -> dict:
    with sqlite3.connect(svc.data / "jobs.sqlite") as conn:
        conn.row_factory = sqlite3.Row
        return dict(conn.execute("SELECT * FROM jobs WHERE id = ?", [job_id]).fetchone())


def test_unreachable_scheduler_keeps_jobs_queued_then_runs_them(svc, cluster):
    c = svc.client
    jid = c.post("/jobs", json=tiny("conical", 141.0)).json()["id"]

    def degraded():
        h = health(svc)
        return h if h["status"] == "degraded" and "dask-unreachable" in [x["cause"] for x in h["causes"]] else None
    h = wait_until(degraded, 30, "/health to report the scheduler unreachable")
    assert h["executor"] == f"dask://127.0.0.1:{cluster.port}" and h["workers"]["executor"] == "dask"
    assert h["workers"]["state"] == "unreachable" and h["workers"]["processes"] == []
    time.sleep(1.5)  # a few reconnection rounds: still waiting, never run by anyone
    job = c.get(f"/jobs/{jid}").json()
    assert job["status"] == "queued" and job["attempts"] == 0 and job["worker"] is None
    assert "unreachable" in job["waiting_for"] and str(cluster.port) in job["waiting_for"], job["waiting_for"]
    assert svc.events(jid) == ["submitted"]

    cluster.start()  # the scheduler comes up on that port: the service connects by itself
    job = wait_status(c, jid, ("succeeded", "failed"), timeout=START_S + JOB_S)
    assert job["status"] == "succeeded", (job, cluster.logs())
    assert job["waiting_for"] is None and ran_on(job) in cluster.workers
    assert health(svc)["status"] == "ok", health(svc)


def test_sweep_runs_on_both_workers_and_results_land_in_the_service_data(svc, cluster):
    cluster.start()
    ready_workers(svc, 2)
    # the plugin set each worker's Numba threads from its PDIMPACT_THREADS, not from --nthreads
    assert [p["threads"] for p in health(svc)["workers"]["processes"]] == [1, 1]
    c = svc.client
    ids = [c.post("/jobs", json=tiny(nose, v)).json()["id"]
           for nose, v in [("conical", 160.0), ("blunt", 161.0), ("conical", 162.0), ("blunt", 163.0)]]
    jobs = [wait_status(c, jid, ("succeeded", "failed", "cancelled")) for jid in ids]
    assert [j["status"] for j in jobs] == ["succeeded"] * len(ids), jobs
    assert {ran_on(j) for j in jobs} == set(cluster.workers)  # both workers ran jobs
    for j in jobs:
        rec = record(svc, j["id"])
        path = Path(rec["result_path"])
        assert path.is_relative_to(svc.data / "results" / j["id"])  # written by the service, in its folder
        data = path.read_bytes()
        assert len(data) == rec["result_size"] and hashlib.sha256(data).hexdigest() == rec["result_sha256"]
        with h5py.File(path, "r") as f:
            assert f["history/velocity"][0] == j["result"]["impact_velocity"] == j["impact_velocity"]
        assert c.get(f"/jobs/{j['id']}/result.h5").content == data
        assert c.get(f"/jobs/{j['id']}/result.xdmf").status_code == 200
        rv = c.get(f"/jobs/{j['id']}/residual-velocity").json()["residual_velocity"]
        assert rv == j["result"]["residual_velocity"]
        assert svc.events(j["id"]) == ["submitted", "claimed", "succeeded"]
    again = c.post("/jobs", json=tiny("conical", 160.0)).json()  # the same scene: the result cache
    assert again["status"] == "succeeded" and again["cached_from"] == ids[0]


def test_a_refining_sweeps_added_members_run_on_dask_too(svc, cluster):
    # the next round is queued by the write that ended the last member (here the service's Dask
    # thread); the executor claims it from the queue as any job
    cluster.start()
    ready_workers(svc, 1)
    c = svc.client
    body = {"noses": ["hemispherical"], "velocities": [31, 61], "preset": "tiny", "refine_limit": True, "budget": 1}
    r = c.post("/sweeps", json=body)
    assert r.status_code == 202, r.text
    sid = r.json()["id"]
    done = wait_until(lambda: (s := c.get(f"/sweeps/{sid}").json())["status"] in ("succeeded", "failed", "cancelled")
                      and s, 3 * JOB_S, "the refining sweep to end", interval=0.3)
    assert done["status"] == "succeeded", (done, cluster.logs())
    assert done["members"] == 3 and done["refinement_stopped"] == "the refinement budget is spent"
    (step,) = done["noses"]["hemispherical"]["refinement"]["added"]
    assert step["added"] == 46.0  # the bracket's midpoint
    added = c.get(f"/jobs/{done['point_jobs'][2]['jobs'][0]}").json()
    assert added["status"] == "succeeded" and ran_on(added) in cluster.workers


def test_cancel_of_a_running_job_stops_its_task(svc, cluster):
    cluster.start()
    ready_workers(svc, 2)
    c = svc.client
    jid = c.post("/jobs", json=long_job(171.0)).json()["id"]
    running = wait_progress(c, jid, 0.05)  # progress comes back from the Dask worker while it runs
    assert running["simulated_time"] > 0 and ran_on(running) in cluster.workers
    t0 = time.monotonic()
    assert c.post(f"/jobs/{jid}/cancel").status_code == 202
    job = wait_status(c, jid, ("cancelled", "succeeded", "failed"), timeout=30)
    print(f"cancel latency {time.monotonic() - t0:.2f} s")  # a figure: a busy machine may take longer
    assert job["status"] == "cancelled", job  # the long job was stopped, not run to its end
    assert svc.events(jid) == ["submitted", "claimed", "cancel-requested", "cancelled"]
    # the worker is free again: the next job runs
    nxt = wait_status(c, c.post("/jobs", json=tiny("conical", 172.0)).json()["id"], ("succeeded", "failed"))
    assert nxt["status"] == "succeeded"


def test_a_worker_killed_mid_job_gives_a_retry_on_the_other(svc, cluster):
    import psutil  # a dependency of distributed

    cluster.start()
    ready_workers(svc, 2)
    c = svc.client
    jid = c.post("/jobs", json=medium_job(181.0)).json()["id"]
    victim = ran_on(wait_progress(c, jid, 0.05))
    nanny = psutil.Process(cluster.workers[victim].proc.pid)
    (worker,) = [p for p in nanny.children() if "spawn_main" in " ".join(p.cmdline())]
    worker.kill()  # SIGKILL mid-run, as the OOM killer would; its nanny starts a new one at the same port
    job = wait_status(c, jid, ("succeeded", "failed", "cancelled"), timeout=2 * JOB_S)
    assert job["status"] == "succeeded", (job, cluster.logs())
    assert job["attempts"] == 2 and ran_on(job) != victim and ran_on(job) in cluster.workers
    assert svc.events(jid) == ["submitted", "claimed", "requeued", "claimed", "succeeded"]
    assert health(svc)["workers"]["lost_workers"] == 1
    # the restarted worker (same address, new process) gets jobs again, and ran nothing twice
    assert victim in ready_workers(svc, 2)
    assert svc.events(jid)[-1] == "succeeded" and record(svc, jid)["attempts"] == 2


def test_scheduler_lost_and_back(svc, cluster):
    cluster.start()
    ready_workers(svc, 1)
    c = svc.client
    running = c.post("/jobs", json=medium_job(191.0)).json()["id"]
    wait_progress(c, running, 0.05)
    cluster.scheduler.kill()  # its workers exit with it (Dask's behaviour), taking the run along

    def unreachable():
        h = health(svc)
        return h if "dask-unreachable" in [x["cause"] for x in h["causes"]] else None
    wait_until(unreachable, 30, "/health to notice the scheduler is gone")
    queued = c.post("/jobs", json=tiny("blunt", 192.0)).json()["id"]
    time.sleep(1.0)
    for jid in (running, queued):  # the running one went back, not counted: it did nothing wrong
        job = c.get(f"/jobs/{jid}").json()
        assert job["status"] == "queued" and "unreachable" in job["waiting_for"] and job["attempts"] == 0, job
    # Dask workers close when their scheduler goes away (docs/dask.md: give them a restart policy)
    wait_until(lambda: not any(p.alive() for p in cluster.workers.values()), 60, "the workers to exit")
    cluster.start()  # the scheduler on the same port, and the workers again
    for jid in (running, queued):
        job = wait_status(c, jid, ("succeeded", "failed"), timeout=START_S + JOB_S)
        assert job["status"] == "succeeded" and job["attempts"] == 1, (job, cluster.logs())
    assert svc.events(running) == ["submitted", "claimed", "released", "claimed", "succeeded"]
    wait_until(lambda: health(svc)["status"] == "ok", 30, "/health ok again")


def test_graceful_stop_releases_a_running_job_uncounted(svc, cluster):
    """Last: it stops the module's service. SIGTERM mid-job: the job goes back to the queue with its
    attempt not counted (a restarted service runs it), as with local workers."""
    cluster.start()
    ready_workers(svc, 1)
    c = svc.client
    jid = c.post("/jobs", json=long_job(201.0)).json()["id"]  # long: the stop always lands mid-run
    wait_progress(c, jid, 0.05)
    assert svc.stop(signal.SIGTERM, timeout=30) in (0, -signal.SIGTERM), svc.log()  # uvicorn re-raises it
    rec = record(svc, jid)
    assert (rec["status"], rec["attempts"], rec["worker"]) == ("queued", 0, None), rec
    assert svc.events(jid) == ["submitted", "claimed", "released"]


def test_dask_task_module_imports_no_web_framework():
    check = ("import service.execution.dask_worker, sys; "
             "print(sorted({m.split('.')[0] for m in sys.modules} & {'fastapi', 'starlette', 'uvicorn', 'numba'}))")
    out = subprocess.run([sys.executable, "-c", check], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"  # numba too: the plugin sets NUMBA_NUM_THREADS before numba loads
