"""The local executor: the service's own worker processes, supervised from one background thread.

start(): take the data folder's lock (one service per queue), warm the Numba cache in a subprocess
(so workers load compiled kernels instead of all compiling at once), spawn `workers` processes
(service.execution.worker), then every `reap_s` seconds: put back jobs whose worker died or whose
lease ran out (a worker that holds a job past its lease is hung: it is killed first, so no job
runs twice at once), and respawn dead workers. stop(): SIGTERM asks workers to stop (within
~0.5 s: the engine polls that often); their jobs go back to the queue without counting an attempt
(a cancel-requested one ends cancelled); stragglers are killed and what they held is released.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from multiprocessing.process import BaseProcess
from pathlib import Path

from ..config import Settings
from ..jobs.store import Store
from .executor import Executor
from .worker import worker_main

_ROOT = Path(__file__).resolve().parents[2]  # the checkout: lets subprocesses import engine/service


def warm_command(settings: Settings) -> tuple[list[str], dict[str, str]]:
    """Command and environment of the warm-up (service.execution.warm) in a fresh interpreter."""
    env = {**os.environ, "NUMBA_NUM_THREADS": str(settings.threads), "PDIMPACT_PARENT_PID": str(os.getpid()),
           "PYTHONPATH": os.pathsep.join([str(_ROOT)] + [p for p in [os.environ.get("PYTHONPATH")] if p])}
    return [sys.executable, "-m", "service.execution.warm"], env


class LocalExecutor(Executor):
    kind = "local"
    slot = "worker"
    low_disk_effect = "workers claim nothing until space is freed"
    backoff_max_s = 10.0

    def __init__(self, settings: Settings, store: Store):
        super().__init__(settings, store)
        self._ctx = mp.get_context("spawn")
        self._procs: list[BaseProcess | None] = [None] * settings.workers
        self._started_at: list[float] = [0.0] * settings.workers
        self._warm_proc: subprocess.Popen | None = None
        self.state = "idle" if settings.workers else "disabled"
        self.warm_result: str | None = None
        self.restarts = 0  # workers respawned after they died

    @property
    def period_s(self) -> float:
        return self.settings.reap_s

    def runs_jobs(self) -> bool:
        return bool(self.settings.workers)

    # -- lifecycle -------------------------------------------------------------------------
    def _begin(self) -> None:
        self.state = "warming" if self.settings.warm else "starting"

    def _prepare(self) -> bool:
        if self.settings.warm:
            ok, msg = self._warm()
            self.warm_result = ("ok " if ok else "failed: ") + msg
            (self.log.info if ok else self.log.warning)("numba cache warm-up %s", self.warm_result)
        if self._stopping.is_set():
            return False
        for i in range(self.settings.workers):
            self._guarded(self._spawn, i)  # one that fails to start is respawned by a round
        self.state = "running"
        return True

    def _round(self) -> bool:
        # dead workers are respawned even when the store refuses the reaping
        return self._guarded(self._check_workers) & self._guarded(self._reap)

    def _interrupt(self) -> None:
        warm = self._warm_proc
        if warm is not None and warm.poll() is None:
            warm.kill()  # stopping during the warm-up: no need to finish compiling

    def _wind_down(self, timeout: float) -> None:
        deadline = time.time() + timeout
        procs = [p for p in self._procs if p is not None]
        for p in procs:
            if p.is_alive():
                p.terminate()  # SIGTERM: the worker stops within ~0.5 s and releases its job
        for p in procs:
            p.join(max(0.1, deadline - time.time()))
        for p in procs:
            if p.is_alive():
                self.log.warning("worker pid %s did not stop in time: killing it", p.pid)
                p.kill()
                p.join(5)
        try:
            for job in self.store.running():  # whatever our workers still held goes back, not counted
                if (job["worker"] or "").startswith(self.instance + ":"):
                    self.store.release(job["id"], job["worker"])
        except Exception as e:  # a locked or full store: the next instance puts them back at start-up
            self.log.warning("could not release the jobs of stopped workers: %s", e)

    # -- supervision -----------------------------------------------------------------------
    def _warm(self) -> tuple[bool, str]:
        cmd, env = warm_command(self.settings)
        t0 = time.time()
        proc = self._warm_proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                                  text=True)
        try:
            out, err = proc.communicate(timeout=self.settings.warm_timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            return False, f"timed out after {self.settings.warm_timeout_s:.0f} s"
        if proc.returncode != 0:
            tail = (err or out).strip().splitlines()[-3:]
            return False, f"exit code {proc.returncode}: {' | '.join(tail)}"
        return True, f"{time.time() - t0:.1f} s"

    def _spawn(self, index: int) -> None:
        self._started_at[index] = time.time()
        p = self._ctx.Process(target=worker_main, name=f"pdimpact-worker-{index}", daemon=True,
                              args=(self.settings, index, self.instance, os.getpid()))
        p.start()
        self._procs[index], self._started_at[index] = p, time.time()
        self.log.info("worker %d started (pid %d)", index, p.pid)

    def _check_workers(self) -> None:
        now = time.time()
        for i, p in enumerate(self._procs):
            if p is None and self._started_at[i] and not self._stopping.is_set():
                self._spawn(i)  # its first start failed
            elif p is not None and not p.is_alive() and not self._stopping.is_set():
                self.log.warning("worker %d (pid %s) exited with code %s", i, p.pid, p.exitcode)
                # put its job back before a new worker could claim anything; a store that
                # refuses does not stop the respawn (its job is still 'running', so unclaimable)
                self._guarded(self._reap)
                if now - self._started_at[i] < 5.0:
                    time.sleep(2.0)  # a worker that dies at start-up: do not spin
                self._spawn(i)
                self.restarts += 1
        # a live worker whose job's lease expired is stuck (no heartbeat): kill it, reap next round
        for job in self.store.running():
            index = self._own_index(job)
            if index is not None and (job["lease_until"] or 0) < now:
                p = self._procs[index]
                if p is not None and p.is_alive() and p.pid == job["worker_pid"] and p.pid is not None:
                    self.log.warning("worker %d holds job %s past its lease: killing it", index, job["id"])
                    os.kill(p.pid, signal.SIGKILL)

    def _own_index(self, job: dict) -> int | None:
        parts = (job.get("worker") or "").split(":")
        if len(parts) == 3 and parts[0] == self.instance and parts[1].isdigit():
            i = int(parts[1])
            return i if i < len(self._procs) else None
        return None

    def _holds(self, job: dict) -> bool | None:
        index = self._own_index(job)
        if index is None:
            return None
        p = self._procs[index]
        return bool(p is not None and p.pid == job["worker_pid"] and p.is_alive())

    # -- what /health and GET /jobs/{id} say -----------------------------------------------
    def _slots(self) -> int:
        return self.settings.workers

    def _not_ready(self) -> str | None:
        if not self.settings.workers:
            return "this service runs no workers (PDIMPACT_WORKERS=0); a service with workers on this data folder runs it"
        if self.state == "warming":
            return "the service is compiling its kernels (first start, about 30-60 s)"
        if self.state in ("idle", "starting"):
            return "the service's worker processes are starting"
        if self.state != "running":
            return f"the worker pool is {self.state}; see /health"
        return None

    def _short_of_runners(self) -> str | None:
        if any(p is None or not p.is_alive() for p in self._procs):
            return "a worker process is being restarted"
        return None

    def _causes(self) -> list[dict]:
        out = []
        if self.state == "running":
            dead = [i for i, p in enumerate(self._procs) if p is not None and not p.is_alive()]
            if dead:
                out.append({"cause": "workers-down", "detail": f"worker(s) {dead} not running; respawning"})
            if not self._supervisor_alive():
                out.append({"cause": "supervisor-stopped", "detail": "the pool's supervisor thread is gone"})
        return out

    def _status(self) -> dict:
        procs = [{"index": i, "pid": p.pid, "alive": p.is_alive()} for i, p in enumerate(self._procs) if p is not None]
        return {"configured": self.settings.workers, "threads_per_worker": self.settings.threads,
                "warm_up": self.warm_result, "processes": procs, "restarts": self.restarts}
