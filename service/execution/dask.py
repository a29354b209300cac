"""The Dask executor (`PDIMPACT_EXECUTOR=dask://HOST:PORT`): jobs from this service's queue run as
tasks on a Dask cluster; everything about a job is still recorded here (docs/dask.md).

One thread of the service drives it, every heartbeat_s: connect to the scheduler (again, after
it went away), look at its workers, collect finished tasks, renew the leases of running jobs
and record their progress, and claim a queued job for each idle, warm worker. The claim is the
local workers' claim (service.jobs.queue): the job's `worker` is `dask-<instance>:<n>@<worker address>`,
one token per claim, and `attempts` counts claims. Each task is pinned to the worker chosen for
it (allow_other_workers=False), so Dask never reruns it behind the store's back: a worker that
leaves with a job puts the job back here (counted, failed after max_attempts) and another worker
claims it. A worker runs one job at a time, with all its cores (service.execution.dask_worker).

The task (service.execution.dask_worker.run_task) gets the scene, not a path: it returns the HDF5
file's bytes and the summary, which service.results.recording records in this data folder (size,
sha256, result cache) exactly as a local worker's file. Cancel and shutdown set the job's `distributed.Event`, which the
task polls; progress comes back on a pub/sub topic. With the scheduler gone, running jobs go back
to the queue (not counted: the job did nothing wrong), queued jobs wait with a reason, /health is
degraded, and nothing ever runs locally; the service reconnects when the scheduler is back.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ..config import Settings
from ..faults import disk_low, result_room
from ..jobs.store import Store
from ..results.recording import RunEnd, persist, record_end, share_cached
from .executor import Executor

CONNECT_S = 5.0        # a connection attempt (and any scheduler call) gives up after this
RECONNECT_MAX_S = 5.0  # retries back off from heartbeat_s up to this
READY = ("ready", "failed")  # warm-up done (a failed one is reported by the jobs themselves)


@dataclass(frozen=True)
class Run:
    """A claimed job running as a Dask task."""

    job: dict
    token: str        # the claim's worker id in the store
    address: str      # the Dask worker it is pinned to
    process: str      # that worker process's token (service.execution.dask_worker._WARM["process"])
    future: Any       # its distributed.Future
    stop_event: str   # name of its distributed.Event
    started: float


def write_returned(target: Path, data: bytes) -> Path:
    """Write a task's HDF5 bytes atomically (as engine.io.hdf5.write_result does) and its XDMF sidecar."""
    from engine.io.xdmf import write_xdmf  # the sidecar names this file, so it is made here

    tmp = target.with_name(target.name + ".part")
    tmp.write_bytes(data)
    os.replace(tmp, target)
    write_xdmf(target)
    return target


def _iso(t: float | None) -> str | None:
    return None if t is None else datetime.fromtimestamp(t, timezone.utc).isoformat(timespec="seconds")


class DaskExecutor(Executor):
    kind = "dask"
    slot = "Dask worker"
    low_disk_effect = "no job is sent to Dask until space is freed"
    backoff_max_s = RECONNECT_MAX_S

    def __init__(self, settings: Settings, store: Store):
        super().__init__(settings, store)
        self.address = settings.dask_address
        self.cause: str | None = None    # why the scheduler cannot be used, while it cannot
        self.since: float | None = None  # since when
        self.client: Any = None   # the distributed.Client while connected
        self.workers: dict = {}   # address -> what its last heartbeat said (see _worker_view)
        self.runs: dict[str, Run] = {}  # claim token -> Run
        self._progress: dict = {}  # claim token -> (fraction, simulated time), from the pub/sub handler
        self._stopping_runs: dict[str, str] = {}  # claim token -> why its stop event was set: cancel, lost
        self._n = 0
        self.lost_workers = 0      # runs whose Dask worker left mid-job

    @property
    def period_s(self) -> float:
        return self.settings.heartbeat_s

    # -- lifecycle -------------------------------------------------------------------------
    def _begin(self) -> None:
        import dask

        # bounded scheduler calls, so a vanished scheduler cannot hold this thread for long
        dask.config.set({"distributed.comm.timeouts.connect": f"{CONNECT_S:.0f}s"})
        self.state = "connecting"

    def _wind_down(self, timeout: float) -> None:
        for token, run in list(self.runs.items()):  # back to the queue, not counted (cancelled if asked)
            self._signal(run)
            try:
                persist(self.store.release, run.job["id"], token, attempts=3)
            except Exception as e:  # the next instance puts it back at start-up
                self.log.warning("could not release job %s: %s", run.job["id"], e)
        self.runs.clear()
        self._close_client()

    # -- the driving thread ----------------------------------------------------------------
    def _round(self) -> bool:
        if self.client is None:
            self._guarded(self._connect)
        # a task that finished wakes the thread (_wake) for the next round at once
        return self.client is not None and self._guarded(self._beat_round)

    def _connect(self) -> None:
        from distributed import Client

        from .dask_worker import PLUGIN_NAME, PROGRESS_TOPIC, WarmPlugin

        try:
            client = Client(self.address, timeout=CONNECT_S, set_as_default=False)
        except (OSError, TimeoutError) as e:
            self._unreachable(f"cannot connect: {e}")
            return
        try:
            client.subscribe_topic(PROGRESS_TOPIC, self._on_progress)
            client.register_plugin(WarmPlugin(), name=PLUGIN_NAME)  # idempotent: warms each worker once
        except Exception as e:
            client.close(timeout=CONNECT_S)
            self._unreachable(f"the scheduler refused the pdimpact worker plugin: {type(e).__name__}: {e}")
            return
        self.client, self.state, self.cause, self.since = client, "running", None, None
        self.log.info("connected to the Dask scheduler at %s", self.address)

    def _unreachable(self, cause: str) -> None:
        if self.state != "unreachable" or self.cause != cause:
            self.log.warning("Dask scheduler %s: %s; jobs stay queued", self.address, cause)
        if self.state != "unreachable":
            self.since = time.time()
        self.state, self.cause = "unreachable", cause
        self.workers = {}

    def _close_client(self) -> None:
        client, self.client = self.client, None
        if client is not None:
            try:
                client.close(timeout=CONNECT_S)
            except Exception as e:  # closing a client whose scheduler is gone may complain
                self.log.debug("closing the Dask client: %s", e)

    def _lose_scheduler(self, cause: str) -> None:
        """The scheduler went away: its tasks are gone with it; their jobs go back, not counted."""
        for token, run in list(self.runs.items()):
            persist(self.store.release, run.job["id"], token)
            self.log.warning("job %s back to the queue: the Dask scheduler went away", run.job["id"])
            self._forget(token)
        self._close_client()
        self._unreachable(cause)

    def _beat_round(self) -> None:
        c = self.client
        try:
            if c.status != "running":
                raise OSError(f"the client is {c.status}")
            info = c.scheduler_info()  # a fresh call with every worker (sync client)
        except Exception as e:
            self._lose_scheduler(f"lost the connection: {type(e).__name__}: {e}")
            return
        self.workers = {a: self._worker_view(w) for a, w in info.get("workers", {}).items()}
        self._collect()
        self._drop_lost_workers()
        self._beat()
        self._reap()
        self._dispatch()

    @staticmethod
    def _worker_view(w: dict) -> dict:
        from .dask_worker import METRIC

        m = (w.get("metrics") or {}).get(METRIC)
        m = m if isinstance(m, dict) else {}
        return {"name": str(w.get("name")), "state": m.get("state", "no-plugin"), "threads": m.get("threads"),
                "warm_up": m.get("warm"), "process": m.get("process")}

    def _on_progress(self, event) -> None:
        """Pub/sub handler (the client's thread): keep the latest progress of each run."""
        _, msg = event
        if isinstance(msg, dict) and msg.get("run") in self.runs:
            self._progress[msg["run"]] = (float(msg["fraction"]), float(msg["time"]))

    # -- one round -------------------------------------------------------------------------
    def _collect(self) -> None:
        for token, run in list(self.runs.items()):
            f = run.future
            if not f.done():
                continue
            try:
                if f.status == "finished":
                    self._record(run, f.result(timeout=60))
                elif f.status == "error":
                    exc = f.exception(timeout=5)
                    self._requeue(run, f"the Dask task failed: {type(exc).__name__}: {exc}")
                else:  # cancelled or lost by the scheduler: the job did nothing wrong
                    persist(self.store.release, run.job["id"], token)
            finally:
                self._forget(token)

    def _record(self, run: Run, out: dict) -> None:
        write = None
        if out.get("status") == "succeeded":
            end = RunEnd("succeeded", summary=out["summary"])
            write = lambda target: write_returned(target, out["h5"])  # noqa: E731
        elif out.get("status") == "failed":
            end = RunEnd("failed", problem=out["problem"])
        else:  # stopped: by our cancel, else without our asking (its scheduler was away too long): run it again
            end = RunEnd("stopped", reason="cancel" if self._stopping_runs.get(run.token) == "cancel" else "unasked")
        status = record_end(self.store, run.job, run.token, self.settings, end, write)
        self.log.info("job %s %s on %s after %.1f s", run.job["id"], status, run.address, time.time() - run.started)

    def _requeue(self, run: Run, reason: str) -> None:
        status = persist(self.store.requeue, run.job["id"], run.token, reason, self.settings.max_attempts)
        self.log.warning("job %s: %s; now %s", run.job["id"], reason, status)

    def _drop_lost_workers(self) -> None:
        """A run whose worker left the scheduler (killed, out of memory, network), or was restarted
        at the same address, is lost: its job goes back counted, as with a dead local worker, and
        the pinned task is cancelled (Dask would otherwise rerun it there, uncounted)."""
        for token, run in list(self.runs.items()):
            w = self.workers.get(run.address)
            # a heartbeat without our metric (None) says nothing about a restart: only gone or another process
            if w is None or (w["process"] is not None and w["process"] != run.process):
                self.lost_workers += 1
                self.client.cancel(run.future)
                self._requeue(run, f"the Dask worker {run.address} was lost")
                self._forget(token)

    def _beat(self) -> None:
        for token, run in list(self.runs.items()):
            fraction, simulated = self._progress.get(token, (None, None))
            owned, cancel = self.store.heartbeat(run.job["id"], token, self.settings.lease_s, fraction, simulated)
            if (cancel or not owned) and token not in self._stopping_runs:
                self._stopping_runs[token] = "cancel" if owned else "lost"
                self._signal(run)

    def _signal(self, run: Run) -> None:
        """Set the run's stop event: the task stops at the engine's next poll (~0.5 s)."""
        from distributed import Event

        if self.client is None:
            return
        try:
            Event(run.stop_event, client=self.client).set()
        except Exception as e:
            self.log.warning("could not signal job %s to stop: %s", run.job["id"], e)

    def _forget(self, token: str) -> None:
        from distributed import Event

        run = self.runs.pop(token, None)
        self._progress.pop(token, None)
        if self._stopping_runs.pop(token, None) is not None and run is not None and self.client is not None:
            try:
                Event(run.stop_event, client=self.client).clear()  # frees it on the scheduler
            except Exception:
                pass

    def _holds(self, job: dict) -> bool | None:
        # a previous instance's job (this one holds the data folder's lock): its service is gone
        return True if job.get("worker") in self.runs else None

    def _dispatch(self) -> None:
        from .dask_worker import run_task

        s = self.settings
        if disk_low(s.data, s.min_free_bytes) is not None:  # its result could not be written here
            return
        busy = {r.address for r in self.runs.values()}
        for address, w in self.workers.items():
            if address in busy or w["state"] not in READY:
                continue
            self._n += 1
            token = f"dask-{self.instance}:{self._n}@{address}"
            job = self.store.claim(token, os.getpid(), s.lease_s, result_room(s.data, s.min_free_bytes))
            if job is None:
                return
            if share_cached(self.store, job, token, s):
                continue
            stop_event = f"pdimpact-stop-{self.instance}-{self._n}"
            try:
                future = self.client.submit(run_task, job["id"], token, job["scene"], stop_event, s.heartbeat_s,
                                            s.lease_s, key=f"pdimpact-{job['id']}-{self.instance}-{self._n}",
                                            workers=[address], allow_other_workers=False, pure=False)
            except Exception:
                persist(self.store.release, job["id"], token)
                raise
            self.runs[token] = Run(job, token, address, w["process"], future, stop_event, time.time())
            future.add_done_callback(lambda _f: self._wake.set())  # called in the client's thread
            self.log.info("job %s -> %s (attempt %d)", job["id"], address, job["attempts"])

    # -- what /health and GET /jobs/{id} say -----------------------------------------------
    def _ready(self) -> list:
        return [a for a, w in self.workers.items() if w["state"] in READY]

    def _slots(self) -> int:
        return len(self._ready())

    def _not_ready(self) -> str | None:
        if self.state in ("idle", "stopped", "crashed"):
            return f"the Dask executor is {self.state}; see /health"
        if self.state == "connecting":
            return f"the service is connecting to the Dask scheduler at {self.address}"
        if self.client is None:
            return (f"the Dask scheduler at {self.address} is unreachable since {_iso(self.since)} ({self.cause}); "
                    f"jobs wait here and start when it is back")
        return None

    def _short_of_runners(self) -> str | None:
        if not self.workers:
            return f"no Dask worker is connected to the scheduler at {self.address}"
        if not self._ready():
            if any(w["state"] == "warming" for w in self.workers.values()):
                return "the Dask workers are compiling their kernels (first start, about 30-60 s)"
            return ("no Dask worker has loaded the pdimpact plugin yet (is pdimpact installed where the workers "
                    "run?)")
        return None

    def _causes(self) -> list[dict]:
        if self.state == "unreachable":
            return [{"cause": "dask-unreachable", "detail": f"the Dask scheduler at {self.address} is unreachable "
                     f"since {_iso(self.since)}: {self.cause}; queued jobs wait, none runs locally"}]
        if self.state == "running" and not self.workers:
            return [{"cause": "dask-no-workers", "detail": f"no Dask worker is connected to {self.address}; "
                     f"queued jobs wait"}]
        return []

    def _status(self) -> dict:
        running = {r.address: r.job["id"] for r in self.runs.values()}
        procs = [{"address": a, "name": w["name"], "alive": True, "state": w["state"], "threads": w["threads"],
                  "warm_up": w["warm_up"], "job": running.get(a)} for a, w in sorted(self.workers.items())]
        return {"scheduler": self.address, "cause": self.cause, "since": _iso(self.since), "processes": procs,
                "running": len(self.runs), "lost_workers": self.lost_workers}
