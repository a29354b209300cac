"""What every answer gets at the edge of the app (ASGI middlewares, outermost first):

- Forwarded headers: `X-Forwarded-For`/`-Proto` are believed only from the proxies named in
  PDIMPACT_FORWARDED_ALLOW_IPS (uvicorn's own ProxyHeadersMiddleware, so the rules are uvicorn's);
  by default from nobody, so a client cannot choose the address its admission cap counts by. The
  connecting address is kept, so the client key is a valid address even when a trusted proxy
  forwards garbage (service.http.access.client_of).
- A `Range` whose unit is not `bytes` is dropped before any route sees it: RFC 9110 §14.2 says
  to ignore it (a full 200), not to refuse it.
- `X-Frame-Options: DENY` and CSP `frame-ancestors 'none'`: no other site frames the lab page
  (or anything else) to trick clicks on its Cancel button.
- Every 4xx/5xx is problem+json: an answer from a lower layer (Starlette's 400 for a bad byte
  range, its 416, ...) that is not gets the same status as an RFC 9457 problem.
"""
from __future__ import annotations

import json
from http import HTTPStatus

from ..problems import PROBLEM_JSON, problem_dict

PEER = "pdimpact.peer"  # scope key: the connecting (address, port), before forwarded headers
FRAME_HEADERS = [(b"x-frame-options", b"DENY"), (b"content-security-policy", b"frame-ancestors 'none'")]


class KeepPeer:
    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] in ("http", "websocket"):
            scope[PEER] = scope.get("client")
        return await self.app(scope, receive, send)


def _range_unit_known(headers: list) -> list:
    out = []
    for k, v in headers:
        if k.lower() == b"range" and not v.strip().lower().startswith(b"bytes="):
            continue  # an unknown unit: ignored, as RFC 9110 asks
        out.append((k, v))
    return out


class Edge:
    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        if scope["method"] in ("GET", "HEAD"):
            scope = {**scope, "headers": _range_unit_known(scope.get("headers") or [])}
        head = scope["method"] == "HEAD"
        state: dict = {"rewrite": None}

        async def wrapped(message):
            if message["type"] == "http.response.start":
                headers = [(k, v) for k, v in message.get("headers", [])
                           if k.lower() not in (b"x-frame-options",)]
                if not any(k.lower() == b"content-security-policy" for k, _ in headers):
                    headers.append(FRAME_HEADERS[1])
                headers.append(FRAME_HEADERS[0])
                ctype = next((v for k, v in headers if k.lower() == b"content-type"), b"")
                status = message["status"]
                if status >= 400 and not ctype.startswith(PROBLEM_JSON.encode()):
                    # hold the lower layer's answer back: it becomes a problem with the same status
                    state["rewrite"] = {"start": {**message, "headers": headers}, "body": b""}
                    return
                return await send({**message, "headers": headers})
            if message["type"] == "http.response.body" and state["rewrite"] is not None:
                r = state["rewrite"]
                r["body"] += message.get("body", b"")
                if message.get("more_body"):
                    return
                return await _send_problem(send, r["start"], r["body"], scope, head)
            return await send(message)

        return await self.app(scope, receive, wrapped)


async def _send_problem(send, start: dict, original: bytes, scope, head: bool) -> None:
    status = start["status"]
    text = original.decode("utf-8", "replace").strip()
    detail = text if text and len(text) <= 300 and text != HTTPStatus(status).phrase else None
    body = json.dumps({**problem_dict(status, None, None, detail), "instance": scope.get("path")}).encode()
    keep = [(k, v) for k, v in start["headers"] if k.lower() not in (b"content-type", b"content-length")]
    headers = keep + [(b"content-type", PROBLEM_JSON.encode()), (b"content-length", str(len(body)).encode())]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": b"" if head else body})
