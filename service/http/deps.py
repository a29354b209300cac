"""The app's shared state as FastAPI dependencies: `store: StoreDep` in a route's signature.

create_app puts the state on app.state; a test can build a small app with its own state, or swap
a dependency with app.dependency_overrides. The getters are async only to skip the thread pool.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Annotated

from fastapi import Depends, Request

from ..config import Settings
from ..execution.executor import Executor
from ..jobs.store import Store
from ..results.figures import FigureCache


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_store(request: Request) -> Store:
    return request.app.state.store


async def get_executor(request: Request) -> Executor:
    return request.app.state.executor


async def get_waiting(request: Request):
    """The executor's waiting_for, or None where the app has no executor (a router tested alone)."""
    executor = getattr(request.app.state, "executor", None)
    return executor.waiting_for if executor is not None else None


async def get_waiting_many(request: Request):
    """waiting_for for a listing: the executor is looked at once per request, on the first queued
    job (not once per row); None without an executor."""
    executor = getattr(request.app.state, "executor", None)
    if executor is None:
        return None
    reasons = None

    def waiting(job: dict):
        nonlocal reasons
        if reasons is None:
            reasons = executor.waiting_reasons()
        return reasons(job)
    return waiting


async def get_figures(request: Request) -> FigureCache:
    return request.app.state.figures


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[Store, Depends(get_store)]
ExecutorDep = Annotated[Executor, Depends(get_executor)]  # the local worker pool or Dask
WaitingDep = Annotated[Callable | None, Depends(get_waiting)]
WaitingManyDep = Annotated[Callable | None, Depends(get_waiting_many)]
FiguresDep = Annotated[FigureCache, Depends(get_figures)]
