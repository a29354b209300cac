"""Where a job's files live under the data folder, and how they are shared and removed.

    data/jobs.sqlite                              records and queue
    data/results/<id>/<attempt>/<id>.h5           fields (engine.io.hdf5 layout), + <id>.xdmf
    data/results/<id>/png/velocity.png, snapshot-<k>.svg, ...   figures, rendered on first request

Each attempt writes into its own folder, so a worker that lost its lease can never clobber the
file of the attempt that replaced it. A cached job gets a hard link to the earlier job's HDF5 file
(no copy, and deleting either job leaves the other intact) and its own XDMF sidecar.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

from ..jobs.ids import is_job_id


def job_dir(results_dir: Path, job_id: str) -> Path:
    if not is_job_id(job_id):  # ids come from URLs: never let one name a path outside the folder
        raise ValueError(f"not a job id: {job_id!r}")
    return results_dir / job_id


def attempt_path(results_dir: Path, job_id: str, attempt: str) -> Path:
    """HDF5 path for one attempt (attempt: e.g. 'a2' or 'cached')."""
    d = job_dir(results_dir, job_id) / attempt
    d.mkdir(parents=True, exist_ok=True)
    return d / f"{job_id}.h5"


def figure_path(results_dir: Path, job_id: str, name: str) -> Path:
    return job_dir(results_dir, job_id) / "png" / name


def link_cached(source_h5: Path, results_dir: Path, job_id: str) -> Path:
    """Share an earlier result: hard link where the filesystem allows, else copy."""
    from engine.io.xdmf import write_xdmf  # light: h5py only, no simulation

    dest = attempt_path(results_dir, job_id, "cached")
    tmp = dest.with_name(dest.name + ".part")
    tmp.unlink(missing_ok=True)
    try:
        os.link(source_h5, tmp)
    except OSError:
        shutil.copyfile(source_h5, tmp)
    os.replace(tmp, dest)
    write_xdmf(dest)  # its own sidecar: the HDF5 name inside is this job's
    return dest


def remove_job_files(results_dir: Path, job_id: str) -> None:
    shutil.rmtree(job_dir(results_dir, job_id), ignore_errors=True)


def remove_other_attempts(results_dir: Path, job_id: str, keep: Path) -> None:
    """After a success, drop folders of earlier, abandoned attempts."""
    base = job_dir(results_dir, job_id)
    for d in base.iterdir() if base.is_dir() else ():
        if d.is_dir() and d.name != "png" and d != keep.parent:
            shutil.rmtree(d, ignore_errors=True)
