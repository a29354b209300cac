"""Faults the service notices and reports: disk space in the data folder, store (SQLite) errors,
supervisor errors. No web imports: workers and the supervisors use this module too.

`FAULTS` is a per-process registry of recent errors by kind ("store", "supervisor"): an error is
reported by /health for `RECENT_S` seconds, or until the same kind succeeds again (a store write
commits, a supervisor round completes). Disk space is measured when asked (shutil.disk_usage).
"""
from __future__ import annotations

import errno
import shutil
import sqlite3
import threading
import time
from pathlib import Path

from .problems import ProblemError

RECENT_S = 60.0          # how long an error counts as recent for /health
RETRY_FULL_S = 30        # Retry-After when the disk is full
RETRY_BUSY_S = 2         # Retry-After when the database is locked or busy
_DISK_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}


class FaultLog:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._last: dict = {}  # kind -> {"at", "message", "count"}

    def record(self, kind: str, message: str) -> None:
        with self._lock:
            prev = self._last.get(kind)
            self._last[kind] = {"at": time.time(), "message": message[:300],
                                "count": (prev["count"] + 1) if prev else 1}

    def clear(self, kind: str) -> None:
        if kind in self._last:
            with self._lock:
                self._last.pop(kind, None)

    def recent(self, window_s: float = RECENT_S) -> dict:
        now = time.time()
        with self._lock:
            return {k: dict(v) for k, v in self._last.items() if now - v["at"] <= window_s}


FAULTS = FaultLog()


def disk_free(folder: Path) -> int | None:
    """Free bytes on the filesystem of folder (its nearest existing parent), None if unknown."""
    p = Path(folder)
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return shutil.disk_usage(p).free
    except OSError:
        return None


def disk_low(folder: Path, min_free_bytes: int) -> int | None:
    """The free bytes when they are below min_free_bytes (or the disk is full), else None."""
    free = disk_free(folder)
    if free is None:
        return None
    return free if (free < min_free_bytes or free == 0) else None


def result_room(folder: Path, min_free_bytes: int) -> int | None:
    """Bytes the data folder can give result files: its free space above the minimum (None if
    unknown)."""
    free = disk_free(folder)
    return None if free is None else free - min_free_bytes


def is_disk_full(exc: BaseException) -> bool:
    """An error that means 'no space': ENOSPC/EDQUOT/EFBIG, or SQLite's 'database or disk is full'
    (also HDF5's wrapped messages, which keep the OS text)."""
    if isinstance(exc, OSError) and exc.errno in _DISK_ERRNOS:
        return True
    text = str(exc).lower()
    return "disk is full" in text or "no space left" in text or "disk quota" in text or "file too large" in text


def insufficient_storage(detail: str) -> ProblemError:
    return ProblemError(507, "insufficient-storage", "Insufficient storage", detail,
                        headers={"Retry-After": str(RETRY_FULL_S)})


def check_space(folder: Path, min_free_bytes: int) -> None:
    """Raise 507 insufficient-storage while the data folder's free space is below the minimum."""
    free = disk_low(folder, min_free_bytes)
    if free is not None:
        raise insufficient_storage(
            f"the data folder has {free} bytes free, below the minimum of {min_free_bytes} "
            f"(PDIMPACT_MIN_FREE_BYTES); new jobs are refused until space is freed")


def store_problem(exc: sqlite3.Error) -> ProblemError:
    """503 store-unavailable for a database that is locked, busy, full or failing: retry later."""
    full = is_disk_full(exc)
    return ProblemError(503, "store-unavailable", "Job store unavailable",
                        f"the job database could not be used ({exc}); retry later",
                        headers={"Retry-After": str(RETRY_FULL_S if full else RETRY_BUSY_S)})
