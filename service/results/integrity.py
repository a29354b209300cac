"""Result files are checked before they are served or shared.

A result file is good when its size (and, where asked, its sha256) matches what the job record
says was written, and h5py opens it and finds what the readers need: the summary and scene
attributes, the history columns (the ledger's too: the energy figure reads them), the points and
the snapshots group, and, where the file has them, snapshot velocities and the whole plate
(/plate) of matching shapes. A file that fails is
*corrupt*: routes answer 410 `result-corrupt`, the record is marked (`result_corrupt`) so the
cache never shares it again, and a resubmitted scene is simulated afresh.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import threading
from pathlib import Path

from engine.columns import HISTORY_FIELDS

from ..jobs.store import Store
from .files import job_dir, link_cached

log = logging.getLogger("pdimpact.integrity")
# History columns a good file may lack: no reader needs them (the CSV writes the columns a file
# holds, GET /jobs/{id}/velocity answers balance_error null without it, no figure draws either).
# Every file the engine wrote holds them too: the history has had all of engine.columns.HISTORY
# since the engine's first version. A column the engine adds later belongs here (with the version
# that added it), or every file written before it would read as corrupt.
OPTIONAL_HISTORY = ("contact_points", "balance_error")
# the columns the readers use: the velocity series and the ledger's terms (the energy figure)
REQUIRED_HISTORY = tuple(k for k in HISTORY_FIELDS if k not in OPTIONAL_HISTORY)
_verified: dict = {}  # (path, size, mtime_ns, inode) -> sha256 already checked in this process
_verified_lock = threading.Lock()


class ResultCorrupt(Exception):
    """The result file is unreadable, truncated, or not what was written."""


def sha256_of(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_structure(path: str | os.PathLike) -> None:
    """Raise ResultCorrupt unless h5py opens the file and finds the datasets the readers use."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            json.loads(f.attrs["summary"])
            json.loads(f.attrs["scene"])
            str(f.attrs["symmetry"])
            hist = f["history"]
            n = None
            for k in REQUIRED_HISTORY:
                if k not in hist:
                    raise ResultCorrupt(f"history/{k} is missing")
                n = hist[k].shape[0] if n is None else n
                if hist[k].shape[0] != n:
                    raise ResultCorrupt(f"history/{k} has {hist[k].shape[0]} rows, not {n}")
            ref, fixed = f["points/reference"], f["points/fixed"]
            if ref.ndim != 2 or ref.shape[1] != 3 or fixed.shape[0] != ref.shape[0]:
                raise ResultCorrupt("points/reference or points/fixed has the wrong shape")
            _check_snapshots(f["snapshots"], "snapshots", ref.shape[0])
            if "plate" in f:  # written since the whole plate is stored (older files lack it)
                _check_plate(f["plate"], ref.shape[0], sorted(f["snapshots"], key=int))
    except ResultCorrupt:
        raise
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as e:  # h5py's and json's errors
        raise ResultCorrupt(f"{type(e).__name__}: {e}") from None


def _check_snapshots(group, where: str, n: int) -> None:
    for k in group:
        g = group[k]
        float(g.attrs["time"])
        for name in ("position", "displacement", "damage") + (("velocity",) if "velocity" in g else ()):
            if name not in g or g[name].shape[0] != n:
                raise ResultCorrupt(f"{where}/{k}/{name} is missing or has the wrong shape")


def _check_plate(plate, n_model: int, snapshots: list) -> None:
    """/plate mirrors the model: a whole number of copies of its points, the same snapshots."""
    n = plate["reference"].shape[0]
    if n % n_model or any(plate[k].shape[0] != n for k in ("clamped", "model_index", "vertices")):
        raise ResultCorrupt("plate/ datasets disagree with each other or with points/reference")
    if sorted(plate["snapshots"], key=int) != snapshots:
        raise ResultCorrupt("plate/snapshots does not hold the same snapshots as snapshots/")
    _check_snapshots(plate["snapshots"], "plate/snapshots", n)


def verify(path: str | os.PathLike | None, size: int | None = None, sha256: str | None = None,
           full: bool = False) -> None:
    """Raise ResultCorrupt (or FileNotFoundError) unless the file at path is good.

    Cheap by default: size against the record, then the structure. full=True also checks the
    sha256 against the record (once per file version in this process)."""
    if not path or not os.path.exists(path):
        raise FileNotFoundError(path)
    st = os.stat(path)
    if size is not None and st.st_size != size:
        raise ResultCorrupt(f"the file has {st.st_size} bytes, {size} were written")
    key = (str(path), st.st_size, st.st_mtime_ns, st.st_ino)
    with _verified_lock:
        known = _verified.get(key)
    if known is not None and (not full or sha256 is None or known == sha256):
        return
    check_structure(path)
    digest = None
    if full and sha256 is not None:
        digest = sha256_of(path)
        if digest != sha256:
            raise ResultCorrupt("its sha256 differs from the one recorded when it was written")
    with _verified_lock:
        if len(_verified) > 4096:
            _verified.clear()
        _verified[key] = digest or known or ""


def fingerprint(path: str | os.PathLike) -> tuple[int, str]:
    """(size, sha256) of a freshly written result, after checking its structure."""
    check_structure(path)
    return os.path.getsize(path), sha256_of(path)


def mark_bad(store: Store, job_id: str, reason: str) -> None:
    """Best effort: a store error here must not hide the corruption from the caller."""
    try:
        store.mark_corrupt(job_id, reason)
    except Exception as e:
        log.warning("could not mark job %s's result as corrupt: %s", job_id, e)


def reuse_cached(store: Store, scene_hash: str, version: str, results_dir: Path, job_id: str,
                 exclude: str | None = None) -> dict | None:
    """Share a good earlier result of the same scene with job_id: returns {"hit", "path",
    "size", "sha256"}, or None (no good result, or sharing failed: simulate instead). Bad
    results found on the way are marked so they are never offered again."""
    for _ in range(8):  # each round marks one bad record, so this ends
        hit = store.find_succeeded(scene_hash, version)
        if hit is None or hit["id"] in (job_id, exclude):
            return None
        try:
            verify(hit["result_path"], hit.get("result_size"), hit.get("result_sha256"), full=True)
        except FileNotFoundError:
            mark_bad(store, hit["id"], "the result file is missing")
            continue
        except ResultCorrupt as e:
            log.warning("cached result of job %s is corrupt (%s): not reused", hit["id"], e)
            mark_bad(store, hit["id"], str(e))
            continue
        try:
            path = link_cached(Path(hit["result_path"]), results_dir, job_id)
            size, digest = (hit["result_size"], hit["result_sha256"]) if hit.get("result_sha256") \
                else fingerprint(path)
        except Exception as e:  # no space, a file that went bad meanwhile, ...: simulate instead
            log.warning("could not share the result of job %s with job %s: %s", hit["id"], job_id, e)
            shutil.rmtree(job_dir(results_dir, job_id), ignore_errors=True)
            return None
        return {"hit": hit, "path": path, "size": size, "sha256": digest}
    return None
