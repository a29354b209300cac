"""A worker process of the local executor: claim a job from the store, run it, record its end.

Runs in a `spawn`ed process (never in the web process). The engine is imported only after
NUMBA_NUM_THREADS is set, so each worker uses its share of the cores. While a job runs, a
heartbeat thread (StoreControl) renews the lease, writes progress and reads the cancel flag from
the store; the simulation polls `should_stop()` at least every ~0.5 s of wall time
(engine.solver.timeloop), so cancellation is cooperative and takes effect within a heartbeat and that.
The thread also notices when the service (parent process) is gone and stops the run, leaving
the job to be recovered by the next service instance. SIGTERM (the executor's stop) sets a flag:
the run stops at the next poll and the job goes back to the queue (or ends cancelled, if a cancel
was requested: a cancelled job is never run again).
"""
from __future__ import annotations

import logging
import os
import signal
import sys
import time

from ..config import Settings
from ..faults import disk_low, result_room
from ..jobs.store import Store
from ..lifeline import tie_to_parent
from ..results.recording import record_end, share_cached
from .control import RunControl
from .run import run_claimed

log = logging.getLogger("pdimpact.worker")


LIVE_ROWS = 200  # the live v(t) keeps between this many and twice as many rows


class StopFlag:
    """Set from a signal handler (a plain attribute: no locks that a handler could deadlock on)."""

    def __init__(self) -> None:
        self.value = False

    def set(self, *_args: object) -> None:
        self.value = True

    def is_set(self) -> bool:
        return self.value


class StoreControl(RunControl):
    """A local run's control: its heartbeat renews the lease and writes progress and the live v(t)
    to the store, and reads the cancel flag; SIGTERM (the stop flag) and a gone parent stop it too.
    Reasons: cancel, shutdown, lost (the lease is someone else's), orphan (the service is gone)."""

    def __init__(self, store: Store, job: dict, worker_id: str, settings: Settings, stop_flag: StopFlag,
                 parent_pid: int):
        super().__init__(f"heartbeat-{job['id']}", settings.heartbeat_s)
        self.store, self.job, self.worker_id, self.settings = store, job, worker_id, settings
        self.stop_flag, self.parent_pid = stop_flag, parent_pid
        self._live: list[tuple[float, float]] = []  # (time s, speed m/s), the history rows so far, thinned
        self._live_sent = 0    # rows in the store's copy

    def row(self, time_s: float, speed: float) -> None:
        """A history row of the running simulation: kept (every other one dropped past LIVE_ROWS)
        for the heartbeat to write (GET /jobs/{id}/live)."""
        self._live.append((time_s, speed))
        if len(self._live) > 2 * LIVE_ROWS:
            self._live = self._live[::2]
            self._live_sent = 0

    def should_stop(self) -> bool:
        if self.reason is None and self.stop_flag.is_set():
            self.reason = "shutdown"
        return self.reason is not None

    def look(self) -> bool:
        if os.getppid() != self.parent_pid:
            self.reason = "orphan"
            return True
        try:
            live = list(self._live)  # a copy: the simulation thread appends meanwhile
            changed = len(live) != self._live_sent
            owned, cancel = self.store.heartbeat(self.job["id"], self.worker_id, self.settings.lease_s,
                                                 *self._progress, live=live if changed else None)
            self._live_sent = len(live)
        except Exception as e:  # a busy or locked database: try again at the next beat
            log.warning("heartbeat for job %s failed: %s", self.job["id"], e)
            return False
        if not owned:
            self.reason = "lost"
        elif cancel:
            self.reason = self.reason or "cancel"
        return False


def run_job(store: Store, job: dict, worker_id: str, settings: Settings, stop_flag: StopFlag, parent_pid: int) -> str:
    """Run one claimed job to its end state; returns the status it recorded (or 'abandoned')."""
    from engine.io.hdf5 import write_result

    if share_cached(store, job, worker_id, settings):
        return "succeeded"
    with StoreControl(store, job, worker_id, settings, stop_flag, parent_pid) as ctl:
        end, result = run_claimed(job["id"], job["scene"], ctl)
        # inside the control: the heartbeat keeps the lease while the file is written
        return record_end(store, job, worker_id, settings, end,
                          None if result is None else (lambda target: write_result(result, target)))


def worker_main(settings: Settings, index: int, instance: str, parent_pid: int) -> None:
    """Entry point of a worker process (multiprocessing target, spawn start method)."""
    os.environ["NUMBA_NUM_THREADS"] = str(settings.threads)  # before numba is imported
    # Simulations yield the CPU to the web process, so status polls stay fast while every core
    # computes (the bursts a request takes cost a run a few per cent). Anything else at normal
    # priority on the machine outranks them too: PDIMPACT_WORKER_NICE=0 turns it off.
    os.nice(settings.worker_nice)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl+C reaches the whole group: the parent decides
    stop_flag = StopFlag()
    signal.signal(signal.SIGTERM, stop_flag.set)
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
    while not stop_flag.is_set() and os.getppid() == parent_pid:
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
            status = run_job(store, job, worker_id, settings, stop_flag, parent_pid)
        except Exception as e:  # the store stayed unwritable: the job's lease runs out and the
            # supervisor puts it back or fails it; this worker carries on
            log.error("job %s: could not record its end (%s: %s)", job["id"], type(e).__name__, e)
            status = "unrecorded"
            time.sleep(1.0)
        log.info("job %s %s after %.1f s", job["id"], status, time.time() - t0)
    store.close()
