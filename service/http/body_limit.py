"""413 for request bodies over the limit: an ASGI middleware and the handler of what it raises."""
from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from ..problems import problem_dict
from .errors import Handler, problem_response


class BodyTooLarge(Exception):
    """A streamed body passed the limit (no Content-Length to refuse it up front)."""

    def __init__(self, limit: int):
        super().__init__(f"request body over {limit} bytes")
        self.limit = limit


class BodyLimit:
    """By Content-Length before the route runs, or while the body streams in."""

    def __init__(self, app, limit: int):
        self.app, self.limit = app, limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        length = dict(scope.get("headers") or []).get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.limit):
            status = 413 if length.isdigit() else 400
            detail = (f"request body over {self.limit} bytes" if status == 413 else "bad Content-Length")
            resp = problem_response({**problem_dict(status, None, None, detail), "instance": scope.get("path")})
            return await resp(scope, receive, send)
        seen = 0

        async def limited():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.limit:
                    raise BodyTooLarge(self.limit)  # raised while the route reads: its handler answers
            return msg

        return await self.app(scope, limited, send)


async def _too_large(request: Request, exc: BodyTooLarge) -> JSONResponse:
    return problem_response(problem_dict(413, None, None, f"request body over {exc.limit} bytes"), request)


def install(app: FastAPI, limit: int) -> None:
    app.add_middleware(BodyLimit, limit=limit)
    handler: Handler = _too_large
    app.add_exception_handler(BodyTooLarge, handler)
