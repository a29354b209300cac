"""Job records by id for the routes, or the problem a missing or unfinished one answers."""
from __future__ import annotations

import os
from collections.abc import Iterator
from concurrent.futures import BrokenExecutor
from contextlib import contextmanager

from ..jobs.ids import is_job_id
from ..jobs.store import Store
from ..problems import ProblemError, public_text
from ..results.integrity import ResultCorrupt, mark_bad, verify


def not_found(job_id: str) -> ProblemError:
    shown = job_id if len(job_id) <= 64 else job_id[:61] + "..."
    return ProblemError(404, "job-not-found", "Job not found", f"no job with id {shown!r}", job_id=shown)


def load_job(store: Store, job_id: str) -> dict:
    """A job or an ensemble by id; a sweep is no job (its routes are /sweeps/{id}): 404 naming them."""
    job = store.get(job_id) if is_job_id(job_id) else None
    if job is None:
        raise not_found(job_id)
    if job.get("kind") == "sweep":
        raise ProblemError(404, "job-not-found", "Job not found",
                           f"{job_id} is a sweep, not a job: see /sweeps/{job_id}", job_id=job_id,
                           links={"sweep": f"/sweeps/{job_id}"})
    return job


def load_sweep(store: Store, sweep_id: str) -> dict:
    """A sweep by id, or 404 (a job's id too: its routes are /jobs/{id})."""
    row = store.get(sweep_id) if is_job_id(sweep_id) else None
    if row is None or row.get("kind") != "sweep":
        shown = sweep_id if len(sweep_id) <= 64 else sweep_id[:61] + "..."
        extra = f" ({shown} is a job: see /jobs/{shown})" if row is not None else ""
        raise ProblemError(404, "sweep-not-found", "Sweep not found", f"no sweep with id {shown!r}{extra}",
                           sweep_id=shown)
    return row


def corrupt(job_id: str, reason: str) -> ProblemError:
    return ProblemError(410, "result-corrupt", "Result file corrupt",
                        f"the result file of job {job_id} is corrupt or truncated ({public_text(reason)}); it is not "
                        f"served and never reused: submit the scene again to simulate it afresh",
                        job_id=job_id)


def missing(job_id: str) -> ProblemError:
    return ProblemError(410, "result-missing", "Result file missing",
                        f"the result file of job {job_id} is gone; submit the scene again")


def finished_job(store: Store, job_id: str, full: bool = False) -> dict:
    """A succeeded simulation job whose result file is still there and good (size and structure;
    full=True also the sha256 recorded when it was written)."""
    job = load_job(store, job_id)
    if job.get("kind") == "ensemble":
        raise ProblemError(409, "ensemble-has-no-fields", "An ensemble has no fields of its own",
                           f"job {job_id} is an ensemble: its members (links.members of GET /jobs/{job_id}) "
                           f"hold the histories, snapshots and files")
    if job["status"] != "succeeded":
        raise ProblemError(409, "job-not-succeeded", "No result",
                           f"job {job_id} is {job['status']}; results exist only for succeeded jobs",
                           job_status=job["status"])
    if not job["result_path"] or not os.path.exists(job["result_path"]):
        raise missing(job_id)
    if job.get("result_corrupt"):
        raise corrupt(job_id, job["result_corrupt"])
    try:
        verify(job["result_path"], job.get("result_size"), job.get("result_sha256"), full=full)
    except FileNotFoundError:
        raise missing(job_id) from None
    except ResultCorrupt as e:
        mark_bad(store, job_id, str(e))
        raise corrupt(job_id, str(e)) from None
    return job


@contextmanager
def reading(store: Store, job_id: str) -> Iterator[None]:
    """Around reads of a verified file: an h5py read error (a chunk whose fletcher32 checksum
    fails: OSError; an object header whose checksum fails: KeyError or RuntimeError) is corruption too."""
    try:
        yield
    except (OSError, KeyError, RuntimeError) as e:
        if isinstance(e, BrokenExecutor):  # the render pool failed, not the file
            raise
        if isinstance(e, FileNotFoundError):
            raise missing(job_id) from None
        mark_bad(store, job_id, f"{type(e).__name__}: {e}")
        raise corrupt(job_id, f"{type(e).__name__}: {e}") from None
