"""A worker process: claim a job from the store, simulate it, write the HDF5 file, record the outcome.

Runs in a `spawn`ed process (never in the web process). The engine is imported only after
NUMBA_NUM_THREADS is set, so each worker uses its share of the cores. While a job runs, a
heartbeat thread renews the lease, writes progress and reads the cancel flag from the store;
the simulation polls `should_stop()` at least every ~0.5 s of wall time (engine.solver.timeloop), so
cancellation is cooperative and takes effect within a heartbeat and that.
The thread also notices when the service (parent process) is gone and stops the run, leaving
the job to be recovered by the next service instance. SIGTERM (the pool's stop) sets a flag: the
run stops at the next poll and the job goes back to the queue (or ends cancelled, if a cancel was
requested: a cancelled job is never run again).
"""
from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time

from .config import Settings
from .faults import disk_low, result_room
from .lifeline import tie_to_parent
from .outcome import persist, problem_for, record_result, share_cached
from .store import Store

log = logging.getLogger("pdimpact.worker")


LIVE_ROWS = 200  # the live v(t) keeps between this many and twice as many rows


class StopFlag:
    """Set from a signal handler (a plain attribute: no locks that a handler could deadlock on)."""

    def __init__(self) -> None:
        self.value = False

    def set(self, *_args) -> None:
        self.value = True

    def is_set(self) -> bool:
        return self.value


class JobControl:
    """Shared state between the simulation (main thread) and the heartbeat thread of one job."""

    def __init__(self, store: Store, job: dict, worker_id: str, settings: Settings, stop_event, parent_pid: int):
        self.store, self.job, self.worker_id, self.settings = store, job, worker_id, settings
        self.stop_event, self.parent_pid = stop_event, parent_pid
        self.reason: str | None = None  # why the run must stop: cancel, shutdown, lost, orphan
        self._progress: tuple = (0.0, 0.0)  # (fraction, simulated time s), written by the callback
        self._live: list = []  # [(time s, speed m/s)], the history rows so far, thinned (GET /jobs/{id}/live)
        self._live_sent = 0    # rows in the store's copy
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._beat, name=f"heartbeat-{job['id']}", daemon=True)

    def __enter__(self) -> JobControl:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._done.set()
        self._thread.join(timeout=5)

    def progress(self, fraction: float, simulated_time: float) -> None:
        self._progress = (fraction, simulated_time)

    __call__ = progress  # simulate() takes this object as its progress callback, for row() below

    def row(self, time_s: float, speed: float) -> None:
        """A history row of the running simulation: kept (every other one dropped past LIVE_ROWS)
        for the heartbeat to write."""
        self._live.append((time_s, speed))
        if len(self._live) > 2 * LIVE_ROWS:
            self._live = self._live[::2]
            self._live_sent = 0

    def should_stop(self) -> bool:
        if self.reason is None and self.stop_event.is_set():
            self.reason = "shutdown"
        return self.reason is not None

    def _beat(self) -> None:
        s = self.settings
        while not self._done.wait(s.heartbeat_s):
            if os.getppid() != self.parent_pid:
                self.reason = "orphan"
                return
            try:
                live = list(self._live)  # a copy: the simulation thread appends meanwhile
                changed = len(live) != self._live_sent
                owned, cancel = self.store.heartbeat(self.job["id"], self.worker_id, s.lease_s, *self._progress,
                                                     live=live if changed else None)
                self._live_sent = len(live)
            except Exception as e:  # a busy or locked database: try again at the next beat
                log.warning("heartbeat for job %s failed: %s", self.job["id"], e)
                continue
            if not owned:
                self.reason = "lost"
            elif cancel:
                self.reason = self.reason or "cancel"


def run_job(store: Store, job: dict, worker_id: str, settings: Settings, stop_event, parent_pid: int) -> str:
    """Run one claimed job to its end state; returns the status it recorded (or 'abandoned')."""
    from engine import Cancelled, Scene, simulate
    from engine.io.hdf5 import write_result
    from engine.model import build_model

    job_id = job["id"]
    if share_cached(store, job, worker_id, settings):
        return "succeeded"
    ctl = JobControl(store, job, worker_id, settings, stop_event, parent_pid)
    with ctl:
        try:
            scene = Scene.model_validate(job["scene"])
            model = build_model(scene)
            result = simulate(scene, progress=ctl, should_stop=ctl.should_stop, model=model)
        except Cancelled:
            if ctl.reason == "cancel":
                persist(store.cancelled, job_id, worker_id)
                return "cancelled"
            if ctl.reason == "shutdown":
                persist(store.release, job_id, worker_id)
                return "queued"
            return "abandoned"  # lease lost or service gone: the job belongs to someone else now
        except Exception as e:  # the engine's refusal or failure becomes the job's problem
            persist(store.fail, job_id, worker_id, problem_for(e, job_id))
            return "failed"
        # the heartbeat keeps the lease while the file is written
        return record_result(store, job, worker_id, settings, result.summary(),
                             lambda target: write_result(result, target))


def worker_main(settings: Settings, index: int, instance: str, parent_pid: int) -> None:
    """Entry point of a worker process (multiprocessing target, spawn start method)."""
    os.environ["NUMBA_NUM_THREADS"] = str(settings.threads)  # before numba is imported
    # Simulations yield the CPU to the web process, so status polls stay fast while every core
    # computes (the bursts a request takes cost a run a few per cent). Anything else at normal
    # priority on the machine outranks them too: PDIMPACT_WORKER_NICE=0 turns it off.
    os.nice(settings.worker_nice)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl+C reaches the whole group: the parent decides
    stop_event = StopFlag()
    signal.signal(signal.SIGTERM, stop_event.set)
    # a SIGKILLed service cannot stop us: its death is a SIGTERM too (even while the engine
    # imports and compiles, before the claim loop's own check of the parent)
    tie_to_parent(parent_pid, signal.SIGTERM)
    logging.basicConfig(level=settings.log_level.upper(), stream=sys.stderr,
                        format=f"%(asctime)s worker-{index} %(levelname)s %(message)s")
    import engine  # noqa: F401  (loads the compiled kernels from the Numba cache)

    store = Store(settings.db_path, settings.busy_timeout_s)
    worker_id = f"{instance}:{index}:{os.getpid()}"
    log.info("worker %s ready (%d Numba threads)", worker_id, settings.threads)
    low_logged = False
    while not stop_event.is_set() and os.getppid() == parent_pid:
        free = disk_low(settings.data, settings.min_free_bytes)
        if free is not None:  # a run now would fail writing its result: leave jobs queued
            if not low_logged:
                log.warning("only %d bytes free in %s (minimum %d): not claiming jobs until space returns",
                            free, settings.data, settings.min_free_bytes)
            low_logged = True
            time.sleep(max(settings.poll_s, 1.0))
            continue
        low_logged = False
        try:
            # only a job whose result fits the room left: the others wait queued (waiting_for)
            job = store.claim(worker_id, os.getpid(), settings.lease_s,
                              result_room(settings.data, settings.min_free_bytes))
        except Exception as e:  # locked database under load: back off and retry
            log.warning("claim failed: %s", e)
            job = None
        if job is None:
            time.sleep(settings.poll_s)
            continue
        t0 = time.time()
        try:
            status = run_job(store, job, worker_id, settings, stop_event, parent_pid)
        except Exception as e:  # the store stayed unwritable: the job's lease runs out and the
            # supervisor puts it back or fails it; this worker carries on
            log.error("job %s: could not record its end (%s: %s)", job["id"], type(e).__name__, e)
            status = "unrecorded"
            time.sleep(1.0)
        log.info("job %s %s after %.1f s", job["id"], status, time.time() - t0)
    store.close()
