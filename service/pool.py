"""The worker pool, supervised from the service process by one background thread.

start(): take the data folder's lock (one pool per queue), warm the Numba cache in a subprocess
(so workers load compiled kernels instead of all compiling at once), spawn `workers` processes,
then every `reap_s` seconds: put back jobs whose worker died or whose lease ran out (a worker
that holds a job past its lease is hung: it is killed first, so no job runs twice at once), and
respawn dead workers. stop(): SIGTERM asks workers to stop (within ~0.5 s: the engine polls that
often); their jobs go back to the queue without counting an attempt (a cancel-requested one ends
cancelled); stragglers are killed and what they held is released.
"""
from __future__ import annotations

import fcntl
import logging
import multiprocessing as mp
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from .config import Settings
from .faults import FAULTS, disk_low
from .store import Store

log = logging.getLogger("pdimpact.pool")
_ROOT = Path(__file__).resolve().parents[1]  # the checkout: lets subprocesses import engine/service


def pid_alive(pid: int | None) -> bool | None:
    """True/False where the OS can tell (same machine), None when pid is unknown."""
    if not pid:
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def lock_data_folder(data: Path):
    """Hold data/service.lock (flock) while the returned file stays open: one service claims from a
    queue. RuntimeError if another process holds it."""
    data.mkdir(parents=True, exist_ok=True)
    f = open(data / "service.lock", "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise RuntimeError(f"another pdimpact service runs workers on {data}; "
                           f"use another --data folder or stop it") from None
    return f


def warm_command(settings: Settings) -> tuple[list, dict]:
    """Command and environment of the warm-up: one tiny simulation in a fresh interpreter, so that
    Numba compiles and caches every kernel once."""
    env = {**os.environ, "NUMBA_NUM_THREADS": str(settings.threads), "PDIMPACT_PARENT_PID": str(os.getpid()),
           "PYTHONPATH": os.pathsep.join([str(_ROOT)] + [p for p in [os.environ.get("PYTHONPATH")] if p])}
    return [sys.executable, "-m", "service.warm"], env


class WorkerPool:
    def __init__(self, settings: Settings, store: Store):
        self.settings, self.store = settings, store
        self.instance = secrets.token_hex(4)
        self._ctx = mp.get_context("spawn")
        self._procs: list = [None] * settings.workers
        self._started_at: list = [0.0] * settings.workers
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock_file = None
        self._warm_proc: subprocess.Popen | None = None
        self.state = "idle" if settings.workers else "disabled"
        self.warm_result: str | None = None
        self.restarts = 0                 # workers respawned after they died
        self.last_error: str | None = None  # the supervisor's last caught error

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        if not self.settings.workers:
            return
        self.acquire_lock()
        self.state = "warming" if self.settings.warm else "starting"
        self._thread = threading.Thread(target=self._supervise, name="pdimpact-pool", daemon=True)
        self._thread.start()

    def acquire_lock(self) -> None:
        """Hold data/service.lock (flock) for the pool's lifetime; RuntimeError if another holds it."""
        if self._lock_file is not None or not self.settings.workers:
            return
        self._lock_file = lock_data_folder(self.settings.data)

    def stop(self, timeout: float = 10.0) -> None:
        if self._thread is None:
            return
        self._stopping.set()
        warm = self._warm_proc
        if warm is not None and warm.poll() is None:
            warm.kill()  # stopping during the warm-up: no need to finish compiling
        self._thread.join(timeout=10)
        deadline = time.time() + timeout
        for p in self._procs:
            if p is not None and p.is_alive():
                p.terminate()  # SIGTERM: the worker stops within ~0.5 s and releases its job
        for p in self._procs:
            if p is not None:
                p.join(max(0.1, deadline - time.time()))
        for p in self._procs:
            if p is not None and p.is_alive():
                log.warning("worker pid %s did not stop in time: killing it", p.pid)
                p.kill()
                p.join(5)
        try:
            for job in self.store.running():  # whatever our workers still held goes back, not counted
                if (job["worker"] or "").startswith(self.instance + ":"):
                    self.store.release(job["id"], job["worker"])
        except Exception as e:  # a locked or full store: the next instance puts them back at start-up
            log.warning("could not release the jobs of stopped workers: %s", e)
        self.state = "stopped"
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None

    # -- supervision -----------------------------------------------------------------------
    def _supervise(self) -> None:
        try:
            self._guarded(self._reap)  # jobs a previous instance left running go back first
            if self.settings.warm:
                ok, msg = self._warm()
                self.warm_result = ("ok " if ok else "failed: ") + msg
                (log.info if ok else log.warning)("numba cache warm-up %s", self.warm_result)
            if self._stopping.is_set():
                return
            for i in range(self.settings.workers):
                self._guarded(self._spawn, i)  # one that fails to start is respawned below
            self.state = "running"
            delay = self.settings.reap_s
            while not self._stopping.wait(delay):
                # a store or disk error (locked, full, I/O) must not end supervision: log it,
                # back off (up to 10 s) and try again; dead workers are still respawned
                ok = self._guarded(self._check_workers) & self._guarded(self._reap)
                if ok:
                    FAULTS.clear("supervisor")
                delay = self.settings.reap_s if ok else min(max(delay, self.settings.reap_s) * 2, 10.0)
        except Exception:
            log.exception("worker pool supervisor crashed")
            self.state = "crashed"

    def _guarded(self, fn, *args) -> bool:
        try:
            fn(*args)
        except Exception as e:
            msg = f"{fn.__name__}: {type(e).__name__}: {e}"
            if msg != self.last_error:
                log.warning("supervisor: %s (retrying)", msg)
            self.last_error = msg
            FAULTS.record("supervisor", msg)
            return False
        return True

    def _warm(self) -> tuple[bool, str]:
        cmd, env = warm_command(self.settings)
        t0 = time.time()
        self._warm_proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            out, err = self._warm_proc.communicate(timeout=self.settings.warm_timeout_s)
        except subprocess.TimeoutExpired:
            self._warm_proc.kill()
            self._warm_proc.communicate()
            return False, f"timed out after {self.settings.warm_timeout_s:.0f} s"
        if self._warm_proc.returncode != 0:
            tail = (err or out).strip().splitlines()[-3:]
            return False, f"exit code {self._warm_proc.returncode}: {' | '.join(tail)}"
        return True, f"{time.time() - t0:.1f} s"

    def _spawn(self, index: int) -> None:
        from .worker import worker_main

        self._started_at[index] = time.time()
        p = self._ctx.Process(target=worker_main, name=f"pdimpact-worker-{index}", daemon=True,
                              args=(self.settings, index, self.instance, os.getpid()))
        p.start()
        self._procs[index], self._started_at[index] = p, time.time()
        log.info("worker %d started (pid %d)", index, p.pid)

    def _check_workers(self) -> None:
        now = time.time()
        for i, p in enumerate(self._procs):
            if p is None and self._started_at[i] and not self._stopping.is_set():
                self._spawn(i)  # its first start failed
            elif p is not None and not p.is_alive() and not self._stopping.is_set():
                log.warning("worker %d (pid %s) exited with code %s", i, p.pid, p.exitcode)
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
                if p is not None and p.is_alive() and p.pid == job["worker_pid"]:
                    log.warning("worker %d holds job %s past its lease: killing it", index, job["id"])
                    os.kill(p.pid, signal.SIGKILL)

    def _own_index(self, job: dict) -> int | None:
        parts = (job.get("worker") or "").split(":")
        if len(parts) == 3 and parts[0] == self.instance and parts[1].isdigit():
            i = int(parts[1])
            return i if i < len(self._procs) else None
        return None

    def _owner_alive(self, job: dict) -> bool | None:
        index = self._own_index(job)
        if index is not None:
            p = self._procs[index]
            return bool(p is not None and p.pid == job["worker_pid"] and p.is_alive())
        # another instance's worker (this one started after a crash): dead if its pid is gone;
        # an orphan still alive stops within a heartbeat, or its lease runs out
        return False if pid_alive(job.get("worker_pid")) is False else None

    def _reap(self) -> None:
        for job_id, status in self.store.reap(self._owner_alive, self.settings.max_attempts):
            log.warning("job %s: worker lost, now %s", job_id, status)

    def waiting_for(self, job: dict) -> str | None:
        return self.waiting_reasons()(job)

    def waiting_reasons(self):
        """waiting_for of any number of queued jobs from one look at the pool (GET /jobs lists many)."""
        from .executor import waiting_reasons

        return waiting_reasons(self._waiting_state(), self.store, self.settings, self.settings.workers, "worker")

    def _waiting_state(self) -> str | None:
        """Why no queued job can start now, whichever it is; None when the pool is ready."""
        s = self.settings
        if not s.workers:
            return "this service runs no workers (PDIMPACT_WORKERS=0); a service with workers on this data folder runs it"
        if self.state == "warming":
            return "the service is compiling its kernels (first start, about 30-60 s)"
        if self.state in ("idle", "starting"):
            return "the service's worker processes are starting"
        if self.state != "running":
            return f"the worker pool is {self.state}; see /health"
        free = disk_low(s.data, s.min_free_bytes)
        if free is not None:
            return (f"the data folder has {free} bytes free, below PDIMPACT_MIN_FREE_BYTES ({s.min_free_bytes}); "
                    f"workers claim nothing until space is freed")
        if any(p is None or not p.is_alive() for p in self._procs):
            return "a worker process is being restarted"
        return None

    def causes(self) -> list:
        out = []
        if self.state == "running":
            dead = [i for i, p in enumerate(self._procs) if p is not None and not p.is_alive()]
            if dead:
                out.append({"cause": "workers-down", "detail": f"worker(s) {dead} not running; respawning"})
            if not (self._thread is not None and self._thread.is_alive()):
                out.append({"cause": "supervisor-stopped", "detail": "the pool's supervisor thread is gone"})
        elif self.state == "crashed":
            out.append({"cause": "supervisor-stopped", "detail": "the pool's supervisor crashed; see the log"})
        return out

    def status(self) -> dict:
        procs = []
        for i, p in enumerate(self._procs):
            if p is not None:
                procs.append({"index": i, "pid": p.pid, "alive": p.is_alive()})
        return {"executor": "local", "state": self.state, "instance": self.instance, "configured": self.settings.workers,
                "threads_per_worker": self.settings.threads, "warm_up": self.warm_result, "processes": procs,
                "restarts": self.restarts, "last_error": self.last_error,
                "supervisor_alive": bool(self._thread is not None and self._thread.is_alive())}
