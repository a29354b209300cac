"""Who runs the queued jobs: the base both executors derive from.

The base owns what does not depend on where jobs run: the data folder's lock (one service claims
from a queue), the supervision thread with its guarded calls and back-off, reaping the jobs whose
runner is gone, the reasons a queued job waits, and the shape of /health's `workers`. A kind
overrides only what differs: how it prepares (the local pool warms the Numba cache and spawns
processes), one round of supervision, who holds a running job, and its own state in words.

Either way the SQLite store is the record of truth: the queue, the leases, the attempts and the
results live in this service's data folder.
"""
from __future__ import annotations

import fcntl
import logging
import os
import secrets
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, ClassVar

from ..config import Settings
from ..faults import FAULTS, disk_low
from ..jobs.store import Store
from .waiting import Reasons, waiting_reasons


def pid_alive(pid: int | None) -> bool | None:
    """True/False where the OS can tell (same machine), None when pid is unknown."""
    if not pid:
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def lock_data_folder(data: Path) -> IO[str]:
    """Hold data/service.lock (flock) while the returned file stays open: one service claims from a
    queue. RuntimeError if another process holds it."""
    data.mkdir(parents=True, exist_ok=True)
    f = open(data / "service.lock", "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise RuntimeError(f"another pdimpact service runs workers on {data}; "
                           f"use another --data folder or stop it") from None
    return f


class Executor(ABC):
    kind: ClassVar[str]         # /health's workers.executor
    slot: ClassVar[str]         # what runs one job at a time, in words ("worker")
    low_disk_effect: ClassVar[str]  # what a data folder below its minimum free space stops, in words

    def __init__(self, settings: Settings, store: Store):
        self.settings, self.store = settings, store
        self.log = logging.getLogger(f"pdimpact.{self.kind}")
        self.instance = secrets.token_hex(4)
        self.state = "idle"  # what /health shows as workers.state (running, warming, unreachable, ...)
        self.last_error: str | None = None  # the supervisor's last caught error
        self._stopping = threading.Event()
        self._wake = threading.Event()  # run the next round now, not after the period
        self._thread: threading.Thread | None = None
        self._lock_file: IO[str] | None = None

    # -- what a kind defines ----------------------------------------------------------------
    @property
    @abstractmethod
    def period_s(self) -> float:
        """Seconds between supervision rounds."""

    backoff_max_s: ClassVar[float]  # rounds that fail back off from period_s up to this

    def runs_jobs(self) -> bool:
        """False where this executor is configured to run nothing (then start and the lock do nothing)."""
        return True

    @abstractmethod
    def _begin(self) -> None:
        """In start(), before the supervision thread: set the state it starts in."""

    def _prepare(self) -> bool:
        """In the supervision thread, before the first round; False: stopping meanwhile, end here."""
        return True

    @abstractmethod
    def _round(self) -> bool:
        """One round of supervision (its steps guarded); True when all of it succeeded."""

    def _interrupt(self) -> None:  # noqa: B027  (optional: most kinds wait on nothing to cut short)
        """In stop(), before the supervision thread is joined: cut short what it may be waiting on."""

    @abstractmethod
    def _wind_down(self, timeout: float) -> None:
        """In stop(), after the supervision thread: stop running jobs; they go back to the queue
        uncounted (a cancel-requested one ends cancelled)."""

    @abstractmethod
    def _holds(self, job: dict) -> bool | None:
        """Whether this executor's runner of a running job is alive; None: not one of this instance's."""

    @abstractmethod
    def _not_ready(self) -> str | None:
        """Why no job can start now, from the executor's own state; None when it is up."""

    @abstractmethod
    def _short_of_runners(self) -> str | None:
        """Why no job can start now though the disk has room (no runner free to take it); None."""

    @abstractmethod
    def _slots(self) -> int:
        """How many jobs it can run at once now."""

    @abstractmethod
    def _status(self) -> dict:
        """The kind's own part of /health's `workers`."""

    def _causes(self) -> list[dict]:
        """The kind's own /health causes while it is not crashed."""
        return []

    # -- lifecycle -------------------------------------------------------------------------
    def acquire_lock(self) -> None:
        """Take data/service.lock for the executor's lifetime; RuntimeError if another holds it."""
        if self._lock_file is None and self.runs_jobs():
            self._lock_file = lock_data_folder(self.settings.data)

    def start(self) -> None:
        """Start running queued jobs in the background (returns at once)."""
        if not self.runs_jobs():
            return
        self.acquire_lock()
        self._begin()
        self._thread = threading.Thread(target=self._supervise, name=f"pdimpact-{self.kind}", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        """Stop: running jobs go back to the queue (a cancel-requested one ends cancelled)."""
        if self._thread is None:
            return
        self._stopping.set()
        self._wake.set()
        self._interrupt()
        self._thread.join(timeout)
        self._wind_down(timeout)
        self.state = "stopped"
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None

    # -- supervision -----------------------------------------------------------------------
    def _supervise(self) -> None:
        try:
            self._guarded(self._reap)  # jobs a previous instance left running go back first
            if not self._prepare():
                return
            delay = self.period_s
            while not self._stopping.is_set():
                # a store or disk error (locked, full, I/O) or a lost connection must not end
                # supervision: it is logged, and the rounds back off until one succeeds again
                ok = self._round()
                if ok:
                    FAULTS.clear("supervisor")
                delay = self.period_s if ok else min(max(delay, self.period_s) * 2, self.backoff_max_s)
                self._wake.wait(delay)
                self._wake.clear()
        except Exception:
            self.log.exception("the %s executor's supervisor crashed", self.kind)
            self.state = "crashed"

    def _guarded(self, fn: Callable[..., Any], *args: Any) -> bool:
        try:
            fn(*args)
        except Exception as e:
            msg = f"{fn.__name__}: {type(e).__name__}: {e}"
            if msg != self.last_error:
                self.log.warning("supervisor: %s (retrying)", msg)
            self.last_error = msg
            FAULTS.record("supervisor", msg)
            return False
        return True

    def _owner_alive(self, job: dict) -> bool | None:
        held = self._holds(job)
        if held is not None:
            return held
        # another instance's runner (this one started after a crash, and holds the lock now): dead
        # if its pid is gone; an orphan still alive stops within a heartbeat, or its lease runs out
        return False if pid_alive(job.get("worker_pid")) is False else None

    def _reap(self) -> None:
        for job_id, status in self.store.reap(self._owner_alive, self.settings.max_attempts):
            self.log.warning("job %s: its runner was lost, now %s", job_id, status)

    def _supervisor_alive(self) -> bool:
        return bool(self._thread is not None and self._thread.is_alive())

    # -- what GET /jobs/{id} and /health say ---------------------------------------------
    def waiting_for(self, job: dict) -> str | None:
        """Why a queued job is not running yet, in words, for GET /jobs/{id}."""
        return self.waiting_reasons()(job)

    def waiting_reasons(self) -> Reasons:
        """waiting_for of many queued jobs, from one look at the executor (GET /jobs)."""
        s = self.settings
        return waiting_reasons(self._waiting_state(), self.store, s.data, s.min_free_bytes, self._slots(), self.slot)

    def _waiting_state(self) -> str | None:
        """Why no queued job can start now, whichever it is; None when the executor is ready."""
        return self._not_ready() or self._low_disk() or self._short_of_runners()

    def _low_disk(self) -> str | None:
        s = self.settings
        free = disk_low(s.data, s.min_free_bytes)
        if free is None:
            return None
        return (f"the data folder has {free} bytes free, below PDIMPACT_MIN_FREE_BYTES ({s.min_free_bytes}); "
                f"{self.low_disk_effect}")

    def causes(self) -> list[dict]:
        """/health causes of a degraded state ({"cause", "detail"}), [] when all is well."""
        if self.state == "crashed":
            return [{"cause": "supervisor-stopped", "detail": f"the {self.kind} executor's supervisor crashed; "
                     f"see the log"}]
        return self._causes()

    def status(self) -> dict:
        """The JSON of /health's `workers`."""
        return {"executor": self.kind, "state": self.state, "instance": self.instance, **self._status(),
                "last_error": self.last_error, "supervisor_alive": self._supervisor_alive()}
