"""Errors as HTTP problem+json answers: our ProblemError, request validation, routing errors
(404, 405) and any unexpected exception (500, logged server-side; the client never sees a
traceback). Bodies that are too large are service.http.body_limit's."""
from __future__ import annotations

import logging
import sqlite3
from collections.abc import Awaitable, Callable
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from ..faults import insufficient_storage, is_disk_full, store_problem
from ..problems import PROBLEM_JSON, ProblemError, problem_dict, public_problem

log = logging.getLogger("pdimpact.service")
# an exception handler: Starlette calls it with the request and an exception of the class it was
# registered for (so the second parameter is that class, not Exception)
Handler = Callable[[Request, Any], Awaitable[Response]]


def problem_response(body: dict, request: Request | None = None, headers: dict | None = None) -> JSONResponse:
    if request is not None:
        body = {**body, "instance": request.url.path}
    return JSONResponse(body, status_code=body["status"], media_type=PROBLEM_JSON, headers=headers)


def _validation_detail(exc: RequestValidationError) -> tuple[str, list]:
    items, parts = [], []
    for e in exc.errors():
        loc = [str(x) for x in e.get("loc", ())]
        where = ".".join(loc[1:] if loc and loc[0] in ("query", "path", "body", "header") else loc)
        msg = e.get("msg", "")
        item = {"field": where, "message": msg, "in": loc[0] if loc else None}
        bounds = {k: v for k, v in (e.get("ctx") or {}).items() if k in ("gt", "ge", "lt", "le")}
        if bounds:  # the range, as POST /jobs' scene errors give it
            item["allowed"] = bounds
        items.append(item)
        parts.append(f"{where}: {msg}" if where else msg)
    return "; ".join(parts), items


async def _problem(request: Request, exc: ProblemError) -> JSONResponse:
    return problem_response(exc.body, request, exc.headers)


async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
    detail, items = _validation_detail(exc)
    return problem_response(problem_dict(422, "invalid-request", "Invalid request", detail, errors=items), request)


async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    detail = exc.detail if isinstance(exc.detail, str) and exc.detail != HTTPStatus(exc.status_code).phrase \
        else None
    if exc.status_code == 404 and detail is None:
        detail = f"no route {request.method} {request.url.path}; see /docs"
    if exc.status_code == 405:
        detail = f"{request.method} is not allowed on {request.url.path}"
    return problem_response(problem_dict(exc.status_code, None, None, detail), request,
                            getattr(exc, "headers", None))


async def _store(request: Request, exc: sqlite3.OperationalError):
    """A locked, busy or full database: 503 with Retry-After (never a 500)."""
    log.warning("store error on %s %s: %s", request.method, request.url.path, exc)
    p = store_problem(exc)
    return problem_response(public_problem(p.body), request, p.headers)


async def _os_error(request: Request, exc: OSError) -> JSONResponse:
    if is_disk_full(exc):  # no space for a file the route writes: 507, retry once space is freed
        log.warning("disk full on %s %s: %s", request.method, request.url.path, exc)
        p = insufficient_storage(f"the data folder is full ({exc.strerror or exc}); retry once space is freed")
        return problem_response(public_problem(p.body), request, p.headers)
    return await _crash(request, exc)


async def _crash(request: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error on %s %s", request.method, request.url.path)
    return problem_response(problem_dict(500, "internal-error", "Internal server error",
                                         "the service hit an unexpected error; its log has the details"), request)


def install(app: FastAPI) -> None:
    """Register the handlers on an app."""
    handlers: list[tuple[type[Exception], Handler]] = [
        (ProblemError, _problem), (RequestValidationError, _invalid), (StarletteHTTPException, _http),
        (sqlite3.OperationalError, _store), (OSError, _os_error), (Exception, _crash)]
    for exc_class, handler in handlers:
        app.add_exception_handler(exc_class, handler)
