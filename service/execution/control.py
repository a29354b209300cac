"""Between a running simulation and a watcher thread of the same process.

The engine calls the control with its progress and asks should_stop() between chunks of steps (at
least every ~0.5 s of wall time, engine.solver.timeloop), so stopping is cooperative. A watcher
thread looks every period_s: it passes the progress on and sets `reason` when the run must stop.
What it looks at is the kind's own: the store's heartbeat for a local worker
(service.execution.worker.StoreControl), the job's Dask event for a task
(service.execution.dask_worker.EventControl).
"""
from __future__ import annotations

import threading
from abc import ABC, abstractmethod


class RunControl(ABC):
    def __init__(self, name: str, period_s: float):
        self.period_s = period_s
        self.reason: str | None = None  # why the run must stop; None while it may go on
        self._progress: tuple[float, float] = (0.0, 0.0)  # (fraction, simulated time s), from the engine
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._watch, name=name, daemon=True)

    def __enter__(self) -> RunControl:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        self._thread.join(timeout=5)

    def progress(self, fraction: float, simulated_time: float) -> None:
        self._progress = (float(fraction), float(simulated_time))

    __call__ = progress  # simulate() takes the control itself as its progress callback

    def should_stop(self) -> bool:
        return self.reason is not None

    def _watch(self) -> None:
        while not self._done.wait(self.period_s):
            if self.look():
                return

    @abstractmethod
    def look(self) -> bool:
        """One look (in the watcher thread): pass the progress on, set `reason` where the run must
        stop; True when there is nothing more to watch."""
