"""HEAD and OPTIONS on every route, and the real `Allow` of a path.

FastAPI routes answer only the methods they declare, so HEAD and OPTIONS would be 405 and a 405
would name only the first route of a path that matched (`Allow: GET` on /jobs/{id}, where DELETE
is allowed too). This middleware answers OPTIONS with 204 and the path's Allow, runs HEAD as GET
and sends the headers without the body, and puts the same Allow on every 405.
"""
from __future__ import annotations

from starlette.routing import Match, Mount

CANDIDATES = ("GET", "POST", "PUT", "PATCH", "DELETE")


def allowed_methods(scope) -> list:
    """Every method some route of the app accepts on this path (HEAD with GET, OPTIONS always),
    sorted; [] when no route has this path. Asks each route whether it fully matches the path
    with each method (routes may be nested routers: only their public `matches` is used)."""
    routes = getattr(getattr(scope.get("app"), "router", None), "routes", [])
    methods: set = set()
    for route in routes:
        if isinstance(route, Mount):  # static files: read-only, whatever the method
            if route.matches({**scope, "type": "http", "method": "GET"})[0] is not Match.NONE:
                methods.add("GET")
            continue
        for method in CANDIDATES:
            if method not in methods and route.matches({**scope, "type": "http", "method": method})[0] is Match.FULL:
                methods.add(method)
    if not methods:
        return []
    if "GET" in methods:
        methods.add("HEAD")
    return sorted(methods | {"OPTIONS"})


class HeadAndOptions:
    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        if scope["method"] not in ("HEAD", "OPTIONS"):
            return await self.app(scope, receive, _true_allow(send, scope))
        allowed = allowed_methods(scope)
        if scope["method"] == "OPTIONS":
            if not allowed:  # no such path: the router's own 404
                return await self.app(scope, receive, send)
            await send({"type": "http.response.start", "status": 204,
                        "headers": [(b"allow", ", ".join(allowed).encode())]})
            return await send({"type": "http.response.body", "body": b""})
        if "GET" not in allowed:  # HEAD where no GET: the app's 404 or 405, sent without a body
            return await self.app(scope, receive, _headers_only(_true_allow(send, scope), {"done": False}))
        return await self._head(scope, receive, send)

    async def _head(self, scope, receive, send):
        state = {"done": False}

        async def after_response():  # a stream (SSE) sees the client gone once the headers are out
            if state["done"]:
                return {"type": "http.disconnect"}
            return await receive()

        await self.app({**scope, "method": "GET"}, after_response, _headers_only(send, state))


def _true_allow(send, scope):
    """A 405 names every method of the path (the router names only its first matching route's)."""
    scope = dict(scope)  # as it came in: routing updates the dict in place (a mount's root_path)

    async def wrapped(message):
        if message["type"] == "http.response.start" and message["status"] == 405:
            allowed = allowed_methods(scope)
            if allowed:
                headers = [(k, v) for k, v in message.get("headers", []) if k.lower() != b"allow"]
                message = {**message, "headers": [*headers, (b"allow", ", ".join(allowed).encode())]}
        return await send(message)
    return wrapped


def _headers_only(send, state):
    async def wrapped(message):
        if state["done"]:
            return
        if message["type"] == "http.response.body":
            state["done"] = True
            return await send({"type": "http.response.body", "body": b"", "more_body": False})
        return await send(message)
    return wrapped
