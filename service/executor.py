"""Who runs the queued jobs: the interface both executors follow, and the choice between them.

`PDIMPACT_EXECUTOR=local` (default): the service's own worker processes (service.pool.WorkerPool).
`dask://HOST:PORT`: tasks on a Dask cluster, driven from a thread of this service
(service.dask_runner.DaskExecutor). Either way the SQLite store is the record of truth: the queue,
the leases, the attempts and the results live in this service's data folder.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from .config import Settings
from .store import Store


class Executor(Protocol):
    settings: Settings
    state: str  # what /health shows as workers.state (running, warming, unreachable, ...)

    def acquire_lock(self) -> None:
        """Take data/service.lock (one service claims from a queue); RuntimeError if another holds it."""

    def start(self) -> None:
        """Start running queued jobs in the background (returns at once)."""

    def stop(self, timeout: float = 10.0) -> None:
        """Stop: running jobs go back to the queue (a cancel-requested one ends cancelled)."""

    def status(self) -> dict:
        """The JSON of /health's `workers`."""

    def causes(self) -> list:
        """/health causes of a degraded state ({"cause", "detail"}), [] when all is well."""

    def waiting_for(self, job: dict) -> str | None:
        """Why a queued job is not running yet, in words, for GET /jobs/{id}."""

    def waiting_reasons(self) -> Callable[[dict], str | None]:
        """waiting_for of many queued jobs, from one look at the executor (GET /jobs)."""


def waiting_reasons(fixed: str | None, store: Store, settings: Settings, slots: int,
                    what: str) -> Callable[[dict], str | None]:
    """An executor's waiting_reasons: its own state (`fixed`, None when it is ready) for every job,
    else per job the room for its result, then the queue (slots of kind `what`): the disk and the
    running jobs looked at once for all the jobs asked about."""
    from .faults import room_reasons

    if fixed is not None:
        return lambda job: fixed
    room = room_reasons(store, settings.data, settings.min_free_bytes)
    queue = queue_reasons(store, slots, what)
    return lambda job: room(job) or queue(job)


def create_executor(settings: Settings, store: Store) -> Executor:
    if settings.dask_address is not None:
        from .dask_runner import DaskExecutor  # imports distributed only when asked for

        return DaskExecutor(settings, store)
    from .pool import WorkerPool

    return WorkerPool(settings, store)


def queue_reasons(store: Store, slots: int, what: str) -> Callable[[dict], str]:
    """Why a queued job waits while its executor is ready: all slots busy, the same scene running
    elsewhere (it then takes that result), or just not claimed yet (within a poll). The running
    jobs are read once, on the first call, for every job asked about."""
    running: list | None = None

    def reason(job: dict) -> str:
        nonlocal running
        if running is None:
            running = store.running()
        if any(r["scene_hash"] == job["scene_hash"] and r["engine_version"] == job["engine_version"] for r in running):
            return "the same scene is running in another job; this one takes its result when that ends"
        if len(running) >= slots:
            return f"all {slots} {what}(s) are running jobs; it starts when one is free"
        return f"a free {what} is about to pick it up"
    return reason

