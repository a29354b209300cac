"""Helpers for the service tests: real SQLite, real worker processes, real uvicorn.

Scenes are `tiny` plates. LONG is a tiny plate with a small explicit time step (5e-9 s, 0.06 x the
bound), so that it runs for several seconds (about 5-6 s on one thread) without stopping early (it
perforates at ~71 us simulated, ~45 % of its 150 us): long enough to cancel it or kill its worker
mid-run.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import httpx

from service.config import Settings

ROOT = Path(__file__).resolve().parents[2]
SUMMARY_KEYS = {"nose", "impact_velocity", "residual_velocity", "perforated", "outcome", "n_points", "n_bonds",
                "n_steps", "dt", "simulated_time", "wall_time_s", "bond_updates_per_s", "energy_balance_error",
                "max_damage", "preset", "dx", "engine_version", "scene_hash",
                "decided", "velocity_drop", "residual_velocity_uncertainty", "uncertainty_method",
                "energy_balance_error_max", "first_contact_time", "last_contact_time",
                "decided_time", "discretisation", "warnings", "rebound_velocity", "outcome_confidence",
                "footprint_damage", "failure"}
STARTUP_S = 300.0  # a cold Numba cache compiles for ~10-30 s; a busy CI box can take longer
JOB_S = 180.0      # upper bound on one tiny job, including a possible first compile
# what a script sends with cancel and delete (any value): a cross-site page cannot (docs/service.md)
WRITE_HEADERS = {"X-Requested-With": "pdimpact-tests"}


def tiny(nose: str = "conical", v: float = 150.0, **sections) -> dict:
    return {"nose": nose, "impact_velocity": v, "preset": "tiny", **sections}


def long_job(v: float = 150.0) -> dict:
    """Runs ~5-6 s on one thread; distinct v gives distinct scenes (no cache hits between tests)."""
    return tiny("conical", v, numerics={"dt": 5e-9, "history_points": 1000})


def wait_until(fn: Callable[[], object], timeout: float, what: str, interval: float = 0.1):
    """Poll fn until it returns something truthy; bounded in time (and so in count)."""
    deadline = time.monotonic() + timeout
    while True:
        out = fn()
        if out:
            return out
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(interval)


def wait_status(client, job_id: str, statuses: tuple, timeout: float = JOB_S) -> dict:
    def check():
        job = client.get(f"/jobs/{job_id}").json()
        return job if job["status"] in statuses else None
    return wait_until(check, timeout, f"job {job_id} to reach {statuses}", interval=0.1)


def wait_progress(client, job_id: str, fraction: float, timeout: float = JOB_S) -> dict:
    def check():
        job = client.get(f"/jobs/{job_id}").json()
        assert job["status"] in ("queued", "running"), job
        return job if job["status"] == "running" and job["progress"] >= fraction else None
    return wait_until(check, timeout, f"job {job_id} running past {fraction}")


def assert_problem(resp, status: int) -> dict:
    assert resp.status_code == status, resp.text
    assert resp.headers["content-type"].startswith("application/problem+json"), resp.headers
    body = resp.json()
    assert body["status"] == status and body["title"] and body["type"]
    assert "Traceback" not in resp.text and 'File "' not in resp.text
    return body


def make_settings(data: Path, workers: int, **kw) -> Settings:
    """Fast supervision for tests: short heartbeats and reaping, same code paths."""
    base = dict(data=data, workers=workers, threads=1, heartbeat_s=0.25, lease_s=10.0, reap_s=0.3, poll_s=0.1,
                warm=False, max_points=50_000, max_end_time=2e-3,
                allowed_hosts=("127.0.0.1", "localhost", "testserver"))  # TestClient sends Host: testserver
    base.update(kw)
    return Settings(**base).checked()


def wait_workers(client, timeout: float = STARTUP_S) -> None:
    def ready():
        w = client.get("/health").json()["workers"]
        return w["state"] == "running" and w["processes"] and all(p["alive"] for p in w["processes"])
    wait_until(ready, timeout, "workers to start", interval=0.2)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveServer:
    """`pdimpact serve` in a subprocess on 127.0.0.1 and a free port (the real CLI, uvicorn, pool)."""

    def __init__(self, data: Path, workers: int, log: Path, threads: int = 1, env: dict | None = None,
                 flags: bool = True):
        """env: more PDIMPACT_* variables; flags=False gives host and port as PDIMPACT_HOST and
        PDIMPACT_PORT instead of --host/--port. workers=0 serves without waiting for workers."""
        self.data, self.workers, self.threads, self.log_path = data, workers, threads, log
        self.extra_env, self.flags = dict(env or {}), flags
        self.proc: subprocess.Popen | None = None
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.client = httpx.Client(base_url=self.url, timeout=30.0, headers=WRITE_HEADERS)

    def start(self) -> LiveServer:
        env = {**os.environ, "PDIMPACT_THREADS": str(self.threads), "PDIMPACT_HEARTBEAT_S": "0.25",
               "PDIMPACT_REAP_S": "0.3", "PDIMPACT_POLL_S": "0.1", "PDIMPACT_LEASE_S": "10",
               "PYTHONPATH": str(ROOT), **self.extra_env}
        cmd = [sys.executable, "-m", "pdimpact.cli", "serve", "--data", str(self.data), "--workers", str(self.workers)]
        if self.flags:
            cmd += ["--host", "127.0.0.1", "--port", str(self.port)]
        else:
            env.update(PDIMPACT_HOST="127.0.0.1", PDIMPACT_PORT=str(self.port))
        self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=self._log, stderr=subprocess.STDOUT)

        def up():
            if self.proc.poll() is not None:
                raise AssertionError(f"server exited with {self.proc.returncode}:\n{self.log()}")
            try:
                return self.client.get("/health").status_code == 200
            except httpx.TransportError:
                return False
        wait_until(up, 60, "the server to answer", interval=0.2)
        if self.workers:
            wait_workers(self.client)
        return self

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-4000:]

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 60.0) -> int:
        if self.proc is None or self.proc.poll() is not None:
            return self.proc.returncode if self.proc else 0
        self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout)
        finally:
            self._log.close()

    def shutdown(self) -> None:
        """End of a fixture: SIGTERM with 30 s to drain, then SIGKILL; the client closed."""
        try:
            self.stop(signal.SIGTERM, timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        self.client.close()

    def worker_pids(self) -> list:
        return [p["pid"] for p in self.client.get("/health").json()["workers"]["processes"] if p["alive"]]

    def events(self, job_id: str) -> list:
        """The store's audit trail, read from the SQLite file directly."""
        import sqlite3
        with sqlite3.connect(self.data / "jobs.sqlite") as conn:
            return [r[0] for r in conn.execute("SELECT kind FROM events WHERE job_id = ? ORDER BY id", [job_id])]


def dumps(body: dict) -> bytes:
    return json.dumps(body).encode()


def causes(client) -> set:
    r = client.get("/health")
    assert r.status_code == 200, r.text
    return {c["cause"] for c in r.json()["causes"]}


def fill(folder, leave: int):
    """Allocate a filler file so that about `leave` bytes stay free; returns its path."""
    path = folder / f"filler-{uuid.uuid4().hex[:6]}"
    size = shutil.disk_usage(folder).free - leave
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        os.posix_fallocate(fd, 0, max(size, 4096))
    finally:
        os.close(fd)
    return path
