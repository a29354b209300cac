"""How a claimed job's end is recorded, whoever ran it: the local worker process or a Dask task.

One code path for both executors: a good earlier result of the same scene is shared instead of
simulating (`share_cached`); an engine error becomes the job's problem (`problem_for`); a run's
end (`RunEnd`) is recorded by `record_end`: a finished run's HDF5 file goes to the attempt's folder
of the service's data folder, is checked and fingerprinted (size, sha256) and recorded
(`record_result`); a failure, a cancel, a stop that puts the job back. Only `write` differs: the
local worker writes the Result itself, the Dask executor writes the bytes a task sent back.
"""
from __future__ import annotations

import logging
import shutil
import sqlite3
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import Settings
from ..faults import disk_free, is_disk_full
from ..jobs.store import Store
from ..problems import problem_dict
from .files import attempt_path, remove_other_attempts
from .integrity import fingerprint, reuse_cached

log = logging.getLogger("pdimpact.recording")
# why a run stopped, when that puts its job back in the queue uncounted: the service shuts down
# (local workers), or a Dask task stopped without the service asking; a cancel ends it cancelled,
# any other reason (its lease lost, its service gone) leaves the job to whoever holds it now
PUT_BACK = ("shutdown", "unasked")


@dataclass(frozen=True)
class RunEnd:
    """How a claimed job's run ended: succeeded (with the summary), failed (with the problem) or
    stopped (with the reason its control gave)."""

    status: str
    summary: dict | None = None
    problem: dict | None = None
    reason: str | None = None


def persist(write: Callable[..., Any], *args: Any, attempts: int = 8, **kw: Any) -> Any:
    """A store write that must land (a job's end state): retried with back-off while the
    database is locked or full (space may come back when a partial file is removed)."""
    delay = 0.25
    for i in range(attempts):
        try:
            return write(*args, **kw)
        except sqlite3.OperationalError as e:
            if i == attempts - 1:
                raise
            log.warning("store write %s failed (%s); retrying in %.2f s", write.__name__, e, delay)
            time.sleep(delay)
            delay = min(delay * 2, 4.0)


def problem_for(exc: BaseException, job_id: str) -> dict:
    """The problem a job ends with when the engine raised exc (never a traceback: that is logged)."""
    from engine import SceneError, SimulationError

    if isinstance(exc, SceneError):
        return problem_dict(422, "invalid-scene", "Invalid scene", str(exc))
    if isinstance(exc, SimulationError):
        return problem_dict(422, "simulation-stopped", "Simulation stopped", str(exc))
    log.error("job %s failed:\n%s", job_id, "".join(traceback.format_exception(exc)))
    return problem_dict(500, "simulation-error", "Simulation failed",
                        "the simulation failed unexpectedly; the service log has the details")


def write_failed(exc: BaseException, settings: Settings, free: int | None) -> dict:
    """The problem a job ends with when its result file cannot be written (free: the bytes free
    in the data folder when it failed, before the partial file was removed)."""
    # never the folder's absolute path: job errors are public (any GET returns them)
    where = f"{free} bytes free in the data folder" if free is not None else "the data folder"
    if is_disk_full(exc) or (free is not None and (free < settings.min_free_bytes or free == 0)):
        return problem_dict(507, "insufficient-storage", "Insufficient storage",
                            f"writing the result file failed: {exc} ({where}); free space and submit "
                            f"the scene again", free_bytes=free)
    return problem_dict(500, "result-write-failed", "Result not written",
                        f"writing the result file failed: {type(exc).__name__}: {exc} ({where})")


def _folder_bytes(folder: Path | None) -> int:
    """Bytes the files in folder take (a partial result before it is removed)."""
    if folder is None:
        return 0
    total = 0
    for p in folder.rglob("*"):
        try:
            total += p.stat().st_blocks * 512 if p.is_file() else 0
        except OSError:
            pass
    return total


def share_cached(store: Store, job: dict, worker_id: str, settings: Settings) -> bool:
    """The same scene may have finished while this job waited in the queue: record its good
    result for this job too (a bad one is marked, and this job simulates afresh)."""
    import engine

    shared = reuse_cached(store, job["scene_hash"], engine.__version__, settings.results_dir, job["id"])
    if shared is None:
        return False
    hit = shared["hit"]
    persist(store.succeed, job["id"], worker_id, hit["result"], str(shared["path"]), cached_from=hit["id"],
            result_size=shared["size"], result_sha256=shared["sha256"])
    return True


def record_result(store: Store, job: dict, worker_id: str, settings: Settings, summary: dict,
                  write: Callable[[Path], Path]) -> str:
    """Write a finished run's file with write(target) into this attempt's folder, check it and
    record the success; returns the status recorded ('abandoned' when the job moved on)."""
    job_id, results = job["id"], settings.results_dir
    folder = None
    try:
        target = attempt_path(results, job_id, f"a{job['attempts']}")
        folder = target.parent
        path = write(target)
        size, digest = fingerprint(path)
    except Exception as e:  # full disk, I/O error: the worker lives
        log.error("job %s: writing the result failed: %s", job_id, e)
        free = disk_free(settings.data)
        written = _folder_bytes(folder)
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)  # the partial file: give the space back
        if is_disk_full(e) or (free is not None and free < settings.min_free_bytes):
            # no room is not the job's fault: back to the queue uncounted, needing more room than
            # it found (what it wrote and what was left), so it is claimed again only once that
            # much is free; never failed for good (a rerun costs its run time, not the result)
            need = max(job.get("need_bytes") or 0, written + (free or 0) + 1)
            persist(store.release, job_id, worker_id, need, f"no room for its result: {need} bytes needed")
            return "queued"
        persist(store.fail, job_id, worker_id, write_failed(e, settings, free))
        return "failed"
    if persist(store.succeed, job_id, worker_id, summary, str(path), result_size=size, result_sha256=digest):
        remove_other_attempts(results, job_id, path)
        return "succeeded"
    return "abandoned"


def record_end(store: Store, job: dict, worker_id: str, settings: Settings, end: RunEnd,
               write: Callable[[Path], Path] | None = None) -> str:
    """Record a claimed job's end (write: how a succeeded run's file is written to a target path);
    returns the status recorded: succeeded, failed, cancelled, queued, or abandoned when the job
    belongs to someone else now (its lease lost, its service gone)."""
    job_id = job["id"]
    if end.status == "succeeded" and end.summary is not None and write is not None:
        return record_result(store, job, worker_id, settings, end.summary, write)
    if end.status == "failed":
        persist(store.fail, job_id, worker_id, end.problem)
        return "failed"
    if end.reason == "cancel":
        persist(store.cancelled, job_id, worker_id)
        return "cancelled"
    if end.reason in PUT_BACK:
        persist(store.release, job_id, worker_id)
        return "queued"
    return "abandoned"
