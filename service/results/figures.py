"""Figures of a job (PNG and SVG: service.results.render), rendered on first request into its
results folder and read from there after.

Rendering (matplotlib) runs in a small pool of processes of its own: in the web process it would
hold the GIL for hundreds of milliseconds per figure, and status polls would wait behind it. The
request's thread only waits for the file."""
from __future__ import annotations

import multiprocessing
import os
import signal
import threading
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from ..lifeline import tie_to_parent
from . import render
from .files import figure_path


def render_file(path: str, kind: str, h5_path: str, k: int | None, options: render.Options = render.DEFAULT) -> bytes:
    """In a render process: the figure at path, rendered the first time (kind: render.KINDS; the
    format is the path's suffix, png or svg; options: size, resolution, scheme)."""
    fmt = Path(path).suffix.lstrip(".")
    return render.cached_figure(Path(path), lambda: render.render(kind, fmt, h5_path, k, options))


def render_curve(path: str | None, doc: dict, fmt: str) -> bytes:
    """In a render process: a sweep's ballistic curve (engine.sweep.curve_figure), kept at path
    the first time when given (a sweep's stored aggregate never changes), else rendered afresh."""
    from engine.sweep import curve_figure

    if path is None:
        return curve_figure(doc, fmt)
    return render.cached_figure(Path(path), lambda: curve_figure(doc, fmt))


def _render_init(service_pid: int) -> None:
    """A render process ends with the service, even a SIGKILLed one (service.lifeline; no kernel
    parent-death signal: the pool starts processes from request threads, which come and go)."""
    tie_to_parent(service_pid, signal.SIGKILL, kernel=False)


class FigureCache:
    """A job's figures by file name, each rendered once (per options) in the render processes."""

    def __init__(self, results_dir: Path, slots: int = 2):
        self.results_dir = results_dir
        self.slots = slots  # rendering is CPU-bound: keep cores for the simulation workers
        self._pool: ProcessPoolExecutor | None = None
        self._locks: dict = {}
        self._guard = threading.Lock()

    def _executor(self) -> ProcessPoolExecutor:
        with self._guard:
            if self._pool is None:  # spawned (no fork of a threaded server), started on first use
                self._pool = ProcessPoolExecutor(self.slots, mp_context=multiprocessing.get_context("spawn"),
                                                 initializer=_render_init, initargs=(os.getpid(),))
            return self._pool

    def get(self, job_id: str, name: str, kind: str, h5_path: str, k: int | None = None,
            options: render.Options = render.DEFAULT) -> bytes:
        """name: the file's name for the default options; other options get a file of their own."""
        stem, dot, ext = name.rpartition(".")
        path = figure_path(self.results_dir, job_id, f"{stem}{options.suffix()}{dot}{ext}")
        with self._guard:
            lock = self._locks.setdefault(str(path), threading.Lock())
        with lock:  # the first request renders, concurrent ones wait and then read the file
            if path.exists():
                return path.read_bytes()
            return self._run(render_file, str(path), kind, str(h5_path), k, options)

    def curve(self, sweep_id: str, fmt: str, doc: dict, final: bool) -> bytes:
        """A sweep's curve.<fmt>: rendered once into its folder when final (the stored aggregate),
        else (a partial curve while members run) rendered on every request."""
        if not final:
            return self._run(render_curve, None, doc, fmt)
        path = figure_path(self.results_dir, sweep_id, f"curve.{fmt}")
        with self._guard:
            lock = self._locks.setdefault(str(path), threading.Lock())
        with lock:
            if path.exists():
                return path.read_bytes()
            return self._run(render_curve, str(path), doc, fmt)

    def _run(self, fn, *args) -> bytes:
        try:
            return self._executor().submit(fn, *args).result()
        except BrokenProcessPool:  # a render process died (killed, out of memory): a fresh pool, once
            self.close()
            return self._executor().submit(fn, *args).result()

    def close(self) -> None:
        with self._guard:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
