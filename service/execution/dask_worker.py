"""What runs on a Dask worker: the warm-up plugin and the task that simulates one claimed job.

The task never touches the service's store or disk: it gets the scene, runs the engine, writes
the HDF5 file into a temporary folder of its own and returns the file's bytes with the summary;
the service (service.execution.dask) records them in its data folder. While it runs, a thread of
the task polls the job's `distributed.Event` (set by the service on cancel or shutdown) and
publishes progress on the `pdimpact-progress` topic (`Worker.log_event`, which the service
subscribes to); the engine calls `should_stop()` about every 0.5 s of wall time. The thread also
stops a run whose scheduler stays out of reach for `orphan_s` (its result could not be delivered)
or whose task Dask has released (the service gave the job up).

Imports stay light at module level (no engine, no numba): a worker unpickles this module before
the plugin sets NUMBA_NUM_THREADS, and the service imports it without compiling anything.
"""
from __future__ import annotations

import logging
import os
import secrets
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from distributed import WorkerPlugin

from .control import RunControl
from .run import run_claimed

log = logging.getLogger("pdimpact.dask_worker")
PLUGIN_NAME = "pdimpact"
PROGRESS_TOPIC = "pdimpact-progress"
METRIC = "pdimpact"  # the worker's heartbeat metric: _WARM

# per worker process: the warm-up runs once even when the plugin is registered again (a service
# that reconnects); read by the metric and the task. `process` tells a worker restarted at the
# same address (a fixed --worker-port) from the one the service sent a job to.
_WARM: dict[str, Any] = {"state": "new", "threads": 0, "warm": None, "process": f"{os.getpid()}-{secrets.token_hex(4)}"}
_WARM_LOCK = threading.Lock()


def cores() -> int:
    """Cores this process may run on (the container's or taskset's share, not the host's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def worker_threads() -> int:
    """Numba threads per job on this worker: PDIMPACT_THREADS in the worker's environment, else its
    cores (a Dask worker runs one job at a time: the service sends it no second one)."""
    raw = os.environ.get("PDIMPACT_THREADS", "").strip()
    if raw:
        try:
            n = int(raw)
        except ValueError:
            n = 0
        if n >= 1:
            return n
        log.warning("PDIMPACT_THREADS=%r on this Dask worker is not an integer >= 1: using its cores", raw)
    return cores()


def _warm() -> None:
    """The warm-up scene (service.execution.warm), so Numba compiles (or loads from its cache)
    every kernel before the first job."""
    from .warm import warm_up

    try:
        wall, _ = warm_up()
        _WARM.update(state="ready", warm=f"ok {wall:.1f} s")
    except Exception as e:  # jobs would fail the same way: say so, and let them report it
        log.exception("pdimpact warm-up failed")
        _WARM.update(state="failed", warm=f"failed: {type(e).__name__}: {e}")
    log.info("pdimpact warm-up %s (%d Numba threads)", _WARM["warm"], _WARM["threads"])


def _metric(worker) -> dict:
    return dict(_WARM)


class WarmPlugin(WorkerPlugin):
    """Sets the worker's Numba thread count and warms the Numba cache once per worker process.

    setup() returns at once: the warm-up runs in a thread, so the worker keeps answering its
    scheduler; the service sends jobs only to workers whose metric says `ready`."""

    idempotent = True  # registering it again (the service reconnects) does not warm again

    def setup(self, worker) -> None:
        worker.metrics[METRIC] = _metric
        with _WARM_LOCK:
            if _WARM["state"] != "new":
                return
            threads = worker_threads()
            if "numba" not in sys.modules:  # read once, when numba is first imported
                os.environ["NUMBA_NUM_THREADS"] = str(threads)
            _WARM.update(state="warming", threads=threads)
        threading.Thread(target=_warm, name="pdimpact-warm", daemon=True).start()


class EventControl(RunControl):
    """A Dask task's control: its watcher polls the job's stop event (set by the service on cancel
    or shutdown) and publishes progress on PROGRESS_TOPIC. Reasons: stop (the event), released
    (Dask let go of the task: nobody wants the result), orphan (no scheduler for orphan_s)."""

    def __init__(self, worker: Any, key: str, run_id: str, stop_event: str, poll_s: float, orphan_s: float):
        from distributed import Event

        super().__init__(f"pdimpact-poll-{run_id}", poll_s)
        self.worker, self.key, self.run_id, self.orphan_s = worker, key, run_id, orphan_s
        self.event = Event(stop_event)
        self.event.client  # noqa: B018  (binds the worker's client here, in the task's thread)
        self._sent: tuple[float, float] | None = None
        self._last_ok = time.monotonic()

    def look(self) -> bool:
        ts = self.worker.state.tasks.get(self.key)
        if ts is None or ts.state in ("cancelled", "released", "forgotten"):
            self.reason = "released"  # the service let go of this task: nobody wants the result
            return True
        try:
            if self.event.is_set():
                self.reason = "stop"
                return True
            self._last_ok = time.monotonic()
        except Exception as e:  # the scheduler is away: it may come back within orphan_s
            if time.monotonic() - self._last_ok > self.orphan_s:
                log.warning("run %s: no scheduler for %.0f s (%s): stopping", self.run_id, self.orphan_s, e)
                self.reason = "orphan"
                return True
        if self._progress != self._sent:
            self._sent = self._progress
            self.worker.log_event(PROGRESS_TOPIC, {"run": self.run_id, "fraction": self._progress[0],
                                                   "time": self._progress[1]})
        return False


def run_task(job_id: str, run_id: str, scene: dict, stop_event: str, poll_s: float, orphan_s: float) -> dict:
    """Simulate one claimed job; returns {"status": succeeded|failed|stopped, ...} for the service:
    succeeded with "summary" and "h5" (the file's bytes), failed with "problem", stopped with
    "reason" (the stop event, a released task, or no scheduler)."""
    from distributed import get_worker

    from engine.io.hdf5 import write_result

    worker = get_worker()
    threads = _WARM["threads"] or worker_threads()
    if threads != _thread_limit():  # numba was imported before the plugin could set the variable
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))  # per thread: this task's
    base = {"worker": worker.address, "threads": threads}
    t0 = time.perf_counter()
    with EventControl(worker, str(worker.get_current_task()), run_id, stop_event, poll_s, orphan_s) as ctl:
        end, result = run_claimed(job_id, scene, ctl)
    if result is None:
        return {**base, "status": end.status, **({"problem": end.problem} if end.status == "failed"
                                                 else {"reason": end.reason})}
    with tempfile.TemporaryDirectory(prefix="pdimpact-") as tmp:  # the worker's disk, not the service's
        path = write_result(result, Path(tmp) / f"{job_id}.h5", xdmf=False)
        data = path.read_bytes()
    log.info("job %s (%s) done in %.1f s", job_id, run_id, time.perf_counter() - t0)
    return {**base, "status": "succeeded", "summary": end.summary, "h5": data}


def _thread_limit() -> int:
    import numba

    return numba.get_num_threads()
