"""The service app: shared state, routers (service.http.routes), error handlers, lifespan. The web
process validates, records, reads and renders; it never runs a simulation (that is the
executor's job: the local worker processes, service.execution.local, or Dask, service.execution.dask).

Routes that touch SQLite, HDF5 or matplotlib are plain `def`, so FastAPI runs them in its thread
pool, off the event loop; only body reading and the SSE stream are `async`.
"""
from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.concurrency import run_in_threadpool
from fastapi.staticfiles import StaticFiles
from uvicorn.middleware.proxy_headers import ProxyHeadersMiddleware

import engine

from ..config import Settings
from ..execution.factory import create_executor
from ..jobs.store import Store
from ..results.figures import FigureCache
from . import body_limit, errors, openapi_doc
from .access import HostAllowList
from .edge import Edge, KeepPeer
from .methods import HeadAndOptions
from .routes import apidocs, events, exports, health, jobs, page, presets, results, sweeps


def _lifespan(start_executor: bool):
    @asynccontextmanager
    async def lifespan(app: FastAPI):
        app.state.settings.results_dir.mkdir(parents=True, exist_ok=True)
        app.state.store.init()
        if start_executor:
            app.state.executor.start()
        try:
            yield
        finally:
            app.state.figures.close()
            if start_executor:
                await run_in_threadpool(app.state.executor.stop)
    return lifespan


def create_app(settings: Settings, start_executor: bool = True) -> FastAPI:
    """The service app. start_executor=False serves the API without starting the executor (tests, or a
    second web front-end); jobs then wait in the queue for a service that runs them."""
    app = FastAPI(title="pdimpact job service", version=engine.__version__, lifespan=_lifespan(start_executor),
                  docs_url=None, redoc_url=None,  # FastAPI's load from a CDN: /docs is routes.apidocs
                  description="Peridynamic perforation simulations as jobs. SI units; errors are RFC 9457 "
                              "problem+json. See docs/service.md.")
    store = Store(settings.db_path, settings.busy_timeout_s)
    app.state.settings, app.state.store = settings, store
    app.state.executor = create_executor(settings, store)  # the local worker pool or the Dask executor
    app.state.figures = FigureCache(settings.results_dir)
    errors.install(app)
    body_limit.install(app, settings.max_body_bytes)
    app.add_middleware(HeadAndOptions)  # HEAD as GET without a body, OPTIONS 204 with Allow
    app.add_middleware(HostAllowList, hosts=settings.hosts)  # a foreign Host gets nothing else
    if settings.forwarded_allow_ips:  # uvicorn's own rules, for the named proxies only (service.http.edge)
        app.add_middleware(ProxyHeadersMiddleware, trusted_hosts=list(settings.forwarded_allow_ips))
        app.add_middleware(KeepPeer)
    app.add_middleware(Edge)  # outermost: frame headers, Range units, problem+json for every error
    if page.STATIC_DIR.is_dir():
        app.mount("/static", StaticFiles(directory=page.STATIC_DIR), name="static")
    for module in (page, health, jobs, events, results, sweeps):  # in this order: paths match first to last
        app.include_router(module.router)
    for module in (exports, presets, apidocs):  # the lab page's: history CSV, scene fields, offline /docs
        app.include_router(module.router)
    openapi_doc.install(app)  # the shared problem answers (400, 404, 409, 410, 422, 503) in the schema
    return app
