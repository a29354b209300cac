"""How many Numba threads a run uses: chosen so that N threads never lose to one.

Every parallel region of a step (the kick-drift, the two colours of the force pass, the closing
kick) waits for its slowest thread. On a core shared with other work one thread is always the
slowest, and on the project's 2-core machine under load 2 threads took 1.5-4x the time of one
(docs/performance.md). The choice:

- numerics.threads given: that count, always (capped at Numba's pool).
- a model below AUTO_MIN_BONDS directed bonds: every thread of the pool only while no other task
  is runnable on the machine (the kernel's run queue, /proc/loadavg, read at the start and every
  RECHECK_S of wall time), else 1. At that size a step is short: on free cores 2 threads still
  gain (tiny 1.5x, coarse 1.6x a step), but beside one busy process they lose 3-30x, and a
  probe window would be most of such a run.
- larger: measured. The first chunks alternate the largest count and 1 (N, 1, N, 1, each a
  window of at least PROBE_S of wall time), the faster per step wins (N only when it is at least
  MARGIN faster), and every RECHECK_S of wall time one window runs at the other count and the
  choice is made again from the latest window of each.

The results do not depend on the choice: the force pass is bit-identical across thread splits
(tests/engine/solver/test_kernel_paths.py), and the other parallel loops are element-wise or, in
elastic_energy, add to each node in an order the split does not change.
"""
from __future__ import annotations

import os
import time
from collections.abc import Callable

import numba

AUTO_MIN_BONDS = 1_000_000  # directed bonds: below, one thread
PROBE_S = 0.05              # wall seconds of one probe window at least
RECHECK_S = 5.0             # wall seconds between two checks of the choice
MARGIN = 0.95               # N threads are kept only when their step takes under MARGIN x one thread's


_limit: int | None = None  # set by limit(): a process that runs one of several jobs side by side


def limit(n: int | None) -> None:
    """Caps the threads an automatic choice may use in this process (None: no cap)."""
    global _limit
    _limit = n


def available_cores() -> int:
    """Cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def others_running(loadavg: str = "/proc/loadavg") -> int | None:
    """Tasks runnable on the machine now besides this thread (the 4th field of /proc/loadavg,
    running/total, counts this thread too); None where the kernel does not say."""
    try:
        with open(loadavg) as f:
            running = int(f.read().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        return None
    return max(0, running - 1)


def free_machine(samples: int = 2, gap_s: float = 5e-4) -> bool:
    """No other task was runnable in any of `samples` looks at the run queue gap_s apart."""
    for k in range(samples):
        if k:
            time.sleep(gap_s)
        if others_running() != 0:
            return False
    return True


def available_threads() -> int:
    """Threads a run may use: Numba's pool, capped at the cores this process may run on (and at
    limit())."""
    n = min(numba.config.NUMBA_NUM_THREADS, available_cores())
    return max(1, min(n, _limit) if _limit else n)


class ThreadChoice:
    """The thread count of each chunk of a run: `count()` before a chunk, `observe(steps, wall_s)`
    after it. requested: numerics.threads (None: choose); n_bonds: the model's directed bonds."""

    def __init__(self, requested: int | None, n_bonds: int, most: int | None = None,
                 free: Callable[[], bool] = free_machine):
        most = available_threads() if most is None else most
        self.most = most
        self.free = free  # small models: whether the machine has nothing else to run now
        self.small = not requested and most > 1 and n_bonds < AUTO_MIN_BONDS
        if requested:
            self.fixed: int | None = min(requested, numba.config.NUMBA_NUM_THREADS)
        elif most <= 1:
            self.fixed = 1
        elif self.small:
            self.fixed = most if free() else 1
        else:
            self.fixed = None
        self.current = self.fixed or most
        self._plan = [] if self.fixed else [most, 1, most, 1]  # probe windows still to run
        self._acc = {most: [0, 0.0], 1: [0, 0.0]}    # this probe window: steps, wall
        self._latest: dict = {}                      # count -> s per step of its latest window
        self._since = 0.0                            # wall since the last choice
        self.switches = 0                            # times the choice changed (for the bench)

    @property
    def measuring(self) -> bool:
        return bool(self._plan)

    def count(self) -> int:
        """The thread count for the next chunk (also set as Numba's count for this thread)."""
        n = self._plan[0] if self._plan else self.current
        if numba.get_num_threads() != n:
            numba.set_num_threads(n)
        return n

    def observe(self, steps: int, wall_s: float) -> None:
        """A chunk of `steps` steps took wall_s at the count count() gave."""
        if self.small:  # the run queue again every RECHECK_S of wall time
            self._since += wall_s
            if self._since >= RECHECK_S:
                best = self.most if self.free() else 1
                self.switches += best != self.fixed
                self.fixed = self.current = best
                self._since = 0.0
            return
        if self.fixed:
            return
        if not self._plan:
            self._since += wall_s
            self._latest[self.current] = wall_s / max(steps, 1)
            if self._since >= RECHECK_S:  # one window at the other count, then one at this one
                other = 1 if self.current != 1 else self.most
                self._plan = [other, self.current]
            return
        c = self._plan[0]
        acc = self._acc[c]
        acc[0] += steps
        acc[1] += wall_s
        if acc[1] < PROBE_S:
            return
        self._latest[c] = acc[1] / acc[0]
        self._acc[c] = [0, 0.0]
        self._plan.pop(0)
        if not self._plan:
            self._decide()

    def _decide(self) -> None:
        t1, tn = self._latest.get(1), self._latest.get(self.most)
        best = self.most if (t1 is not None and tn is not None and tn < MARGIN * t1) else 1
        if best != self.current:
            self.switches += 1
        self.current = best
        self._since = 0.0
