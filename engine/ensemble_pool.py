"""Runs of a group (ensemble members, sweep points) side by side: one process per core, one
Numba thread each.

A member is a small model (the coarse full plate: 150 k bonds) whose step does not scale over
threads on a shared machine (solver.threads), while separate runs share nothing: N members on C
cores take about N/C runs' time. Processes are started with `spawn` (a forked Numba thread pool is
not safe to use), each with NUMBA_NUM_THREADS=1 set before Numba loads, and load the compiled
kernels from Numba's cache. A run's results do not depend on the process or the thread count
that ran it (solver.threads), so the members are identical to serial ones, in the same order.
"""
from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from .errors import Cancelled, SimulationError
from .scene import Scene

POLL_S = 0.5  # how often the parent asks should_stop while members run, s


def _one_thread() -> None:
    """Worker initializer: every run in this process uses one thread (numerics.threads, where a
    scene sets it, still wins: simulate honours it up to Numba's pool, here 1)."""
    os.environ["NUMBA_NUM_THREADS"] = "1"
    from .solver import threads

    threads.limit(1)


def _run(scene: Scene):
    from .solver.timeloop import simulate

    return simulate(scene)


def default_workers(runs: int) -> int:
    """Processes for `runs` runs: one per core this process may use, at most one per run."""
    from .solver.threads import available_cores

    return max(1, min(runs, available_cores()))


def run_many(scenes: list, workers: int | None = None, progress: Callable[[float, float], None] | None = None,
             should_stop: Callable[[], bool] | None = None, failed: list | None = None) -> list:
    """simulate() of every scene, `workers` processes at a time (default: one per core); returns
    the Results in the order of `scenes`. progress(fraction, 0.0) hears each finished run;
    should_stop() is asked every POLL_S and, returning True, stops the workers and raises
    Cancelled. workers=1 runs the scenes here, one after the other. A run a guard stops
    (SimulationError) raises, unless `failed` is a list: then (index, message) goes there, its
    Result is None and the other runs go on."""
    from .solver.timeloop import simulate

    workers = default_workers(len(scenes)) if workers is None else max(1, min(workers, len(scenes)))
    if workers == 1:
        out: list = []  # Results, None where `failed` took a guard's stop
        for k, sc in enumerate(scenes):
            sub = None if progress is None else (lambda f, t, k=k: progress((k + f) / len(scenes), t))
            try:
                out.append(simulate(sc, progress=sub, should_stop=should_stop))
            except SimulationError as e:
                if failed is None:
                    raise
                failed.append((k, str(e)))
                out.append(None)
        return out
    ctx = multiprocessing.get_context("spawn")
    saved = os.environ.get("NUMBA_NUM_THREADS")
    os.environ["NUMBA_NUM_THREADS"] = "1"  # inherited by the children as they spawn (before Numba loads)
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_one_thread)
    try:
        futures = {pool.submit(_run, sc): k for k, sc in enumerate(scenes)}
    finally:
        if saved is None:
            os.environ.pop("NUMBA_NUM_THREADS", None)
        else:
            os.environ["NUMBA_NUM_THREADS"] = saved
    results: list = [None] * len(scenes)
    pending = set(futures)
    try:
        while pending:
            done, pending = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
            for f in done:
                try:
                    results[futures[f]] = f.result()  # a member's error is raised here, as in a serial run
                except SimulationError as e:
                    if failed is None:
                        raise
                    failed.append((futures[f], str(e)))
            if done and progress is not None:
                progress((sum(r is not None for r in results) + len(failed or ())) / len(scenes), 0.0)
            if pending and should_stop is not None and should_stop():
                raise Cancelled(f"cancelled with {len(pending)} of {len(scenes)} runs unfinished")
    except BaseException:
        _stop(pool)
        raise
    pool.shutdown()
    return results


def _stop(pool: ProcessPoolExecutor) -> None:
    """Ends the pool's workers now (a running member would otherwise finish first)."""
    procs = list(getattr(pool, "_processes", {}).values())  # the executor has no public handle on them
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + 5.0
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))


def simulate_ensemble_parallel(scene: Scene, members: int, workers: int | None = None,
                               progress: Callable[[float, float], None] | None = None,
                               should_stop: Callable[[], bool] | None = None) -> tuple[dict, list]:
    """ensemble.simulate_ensemble with the members run side by side (run_many): the same
    (summary, results), the members identical to serial ones; the summary's wall_time_s is the
    members' wall times summed, as there."""
    from .ensemble import aggregate, member_scenes

    results = run_many(member_scenes(scene, members), workers, progress, should_stop)
    return aggregate(scene, [r.summary() for r in results]), results
