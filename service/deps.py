"""The app's shared state as FastAPI dependencies: `store: StoreDep` in a route's signature.

create_app puts the state on app.state; a test can build a small app with its own state, or swap
a dependency with app.dependency_overrides. The getters are async only to skip the thread pool.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Annotated

from fastapi import Depends, Request

from .config import Settings
from .executor import Executor
from .png_cache import PngCache
from .store import Store


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_store(request: Request) -> Store:
    return request.app.state.store


async def get_pool(request: Request) -> Executor:
    return request.app.state.pool


async def get_waiting(request: Request):
    """The executor's waiting_for, or None where the app has no executor (a router tested alone)."""
    pool = getattr(request.app.state, "pool", None)
    return pool.waiting_for if pool is not None else None


async def get_waiting_many(request: Request):
    """waiting_for for a listing: the executor is looked at once per request, on the first queued
    job (not once per row); None without an executor."""
    pool = getattr(request.app.state, "pool", None)
    if pool is None:
        return None
    reasons = None

    def waiting(job: dict):
        nonlocal reasons
        if reasons is None:
            reasons = pool.waiting_reasons()
        return reasons(job)
    return waiting


async def get_pngs(request: Request) -> PngCache:
    return request.app.state.pngs


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[Store, Depends(get_store)]
PoolDep = Annotated[Executor, Depends(get_pool)]  # the executor (local pool or Dask)
WaitingDep = Annotated[Callable | None, Depends(get_waiting)]
WaitingManyDep = Annotated[Callable | None, Depends(get_waiting_many)]
PngsDep = Annotated[PngCache, Depends(get_pngs)]
