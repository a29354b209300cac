"""RFC 9457 problem details (application/problem+json) for every error the service answers.

Problem types are tag URIs (`tag:pdimpact,2025:<name>`, listed in docs/service.md); plain HTTP
errors use `about:blank` with the status phrase as title, as RFC 9457 §4.2.1 suggests. Handlers
cover our own ProblemError, request validation, routing errors (404, 405), bodies that are too
large, and any unexpected exception (500, logged server-side; the client never sees a traceback).
"""
from __future__ import annotations

import logging
from http import HTTPStatus
from typing import Optional

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

PROBLEM_JSON = "application/problem+json"
TYPE_PREFIX = "tag:pdimpact,2025:"

log = logging.getLogger("pdimpact.service")


def problem_dict(status: int, kind: Optional[str], title: Optional[str] = None, detail: Optional[str] = None,
                 **extra) -> dict:
    """A problem object; kind None means about:blank with the standard status phrase."""
    phrase = HTTPStatus(status).phrase
    out = {"type": TYPE_PREFIX + kind if kind else "about:blank", "title": title or phrase, "status": status}
    if detail:
        out["detail"] = detail
    out.update({k: v for k, v in extra.items() if v is not None})
    return out


class ProblemError(Exception):
    """Raise from a route to answer with a problem; headers e.g. Allow or Retry-After."""

    def __init__(self, status: int, kind: Optional[str] = None, title: Optional[str] = None,
                 detail: Optional[str] = None, headers: Optional[dict] = None, **extra):
        super().__init__(detail or title or str(status))
        self.status, self.headers = status, headers or {}
        self.body = problem_dict(status, kind, title, detail, **extra)


def problem_response(body: dict, request: Optional[Request] = None, headers: Optional[dict] = None) -> JSONResponse:
    if request is not None:
        body = {**body, "instance": request.url.path}
    return JSONResponse(body, status_code=body["status"], media_type=PROBLEM_JSON, headers=headers)


def _validation_detail(exc: RequestValidationError) -> tuple[str, list]:
    items, parts = [], []
    for e in exc.errors():
        loc = [str(x) for x in e.get("loc", ())]
        where = ".".join(loc[1:] if loc and loc[0] in ("query", "path", "body", "header") else loc)
        msg = e.get("msg", "")
        items.append({"field": where, "message": msg, "in": loc[0] if loc else None})
        parts.append(f"{where}: {msg}" if where else msg)
    return "; ".join(parts), items


def install(app: FastAPI) -> None:
    """Register the handlers on an app."""

    @app.exception_handler(ProblemError)
    async def _problem(request: Request, exc: ProblemError):
        return problem_response(exc.body, request, exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        detail, items = _validation_detail(exc)
        return problem_response(problem_dict(422, "invalid-request", "Invalid request", detail, errors=items),
                                request)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        detail = exc.detail if isinstance(exc.detail, str) and exc.detail != HTTPStatus(exc.status_code).phrase \
            else None
        if exc.status_code == 404 and detail is None:
            detail = f"no route {request.method} {request.url.path}; see /docs"
        if exc.status_code == 405:
            detail = f"{request.method} is not allowed on {request.url.path}"
        return problem_response(problem_dict(exc.status_code, None, None, detail), request,
                                getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def _crash(request: Request, exc: Exception):
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem_response(problem_dict(500, "internal-error", "Internal server error",
                                             "the service hit an unexpected error; its log has the details"),
                                request)
