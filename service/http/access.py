"""Who may talk to the service: the Host allow-list (a middleware), the bearer token on the routes
that create, cancel or delete (a dependency), the JSON-only rule for POST bodies and the client
identity the admission caps count by.

GET routes stay open, token or not: results and the lab page are readable by anyone who reaches
the port (bind to loopback, the default, or put the service behind something that checks who
reads). Writes need `Authorization: Bearer <PDIMPACT_TOKEN>` once a token is set.
"""
from __future__ import annotations

import hmac
import ipaddress
from typing import Any

from fastapi import Depends, Request

from ..problems import ProblemError, problem_dict
from .edge import PEER
from .errors import problem_response

# cross-site HTML forms can send only these without a CORS preflight: a POST must not accept them
FORM_MEDIA = ("application/x-www-form-urlencoded", "multipart/form-data", "text/plain")


def host_name(value: str) -> str:
    """The host part of a Host header, lower case, without the port ("[::1]:8000" -> "::1")."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1:value.find("]")] if "]" in value else value
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


class HostAllowList:
    """400 problem for a Host header that is not one of the allowed names (DNS rebinding: a page
    on evil.example that resolves to 127.0.0.1 still sends `Host: evil.example`)."""

    def __init__(self, app, hosts: frozenset):
        self.app, self.hosts = app, hosts

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket") or "*" in self.hosts:
            return await self.app(scope, receive, send)
        raw = dict(scope.get("headers") or []).get(b"host")
        name = host_name(raw.decode("latin-1")) if raw is not None else None
        if name in self.hosts:
            return await self.app(scope, receive, send)
        shown = "no Host header" if name is None else f"Host {name[:100]!r}"
        detail = (f"{shown} is not one this service answers to; allowed: {', '.join(sorted(self.hosts))} "
                  f"(PDIMPACT_ALLOWED_HOSTS)")
        resp = problem_response({**problem_dict(400, "host-not-allowed", "Host not allowed", detail),
                                 "instance": scope.get("path")})
        return await resp(scope, receive, send)


def media_type(request: Request) -> str:
    return request.headers.get("content-type", "").split(";")[0].strip().lower()


def is_json(media: str) -> bool:
    return media == "application/json" or (media.startswith("application/") and media.endswith("+json"))


def _unsupported(detail: str) -> ProblemError:
    return ProblemError(415, None, None, detail, headers={"Accept-Post": "application/json"})


def require_json(request: Request) -> None:
    """A POST that carries a body: JSON only (415 otherwise)."""
    media = media_type(request)
    if not is_json(media):
        raise _unsupported(f"send the scene as JSON (Content-Type: application/json), not {media or 'no content type'}")


async def json_or_no_body(request: Request) -> None:
    """A POST without a body of its own (cancel): no body, or a JSON one; never a form, so that
    a cross-site form post cannot cancel a job."""
    media = media_type(request)
    if media:
        if not is_json(media):
            raise _unsupported(f"this route takes no body; {media} is refused (send none, or JSON)")
        return
    length = request.headers.get("content-length")
    if (length is not None and length.strip() not in ("", "0")) or "transfer-encoding" in request.headers:
        raise _unsupported("this route takes no body; a body without Content-Type is refused")


WRITE_HEADER = "X-Requested-With"  # any value; what the lab page and the curl examples send


async def require_write_intent(request: Request) -> None:
    """Cancel and delete need a JSON content type, `X-Requested-With` or `Authorization`: none of
    these can a cross-site page send without a CORS preflight (which the service never grants),
    so a plain link, form or body-less fetch from another site cannot cancel or delete, token or not."""
    h = request.headers
    if is_json(media_type(request)) or h.get("x-requested-with", "").strip() or h.get("authorization", "").strip():
        return
    raise ProblemError(400, "write-header-required", "Write needs a header",
                       f"{request.method} {request.url.path} changes a job: send the header {WRITE_HEADER} "
                       f"(any value, e.g. {WRITE_HEADER}: curl), a JSON body (Content-Type: application/json) "
                       f"or Authorization; a cross-site page cannot send any of them, so it cannot cancel or delete")


def _bearer(request: Request) -> str | None:
    scheme, _, value = request.headers.get("authorization", "").strip().partition(" ")
    return value.strip() if scheme.lower() == "bearer" and value.strip() else None


async def require_token(request: Request) -> None:
    """401 with `WWW-Authenticate: Bearer` unless the request carries the configured token."""
    token = request.app.state.settings.token
    if token is None:
        return
    given = _bearer(request)
    if given is not None and hmac.compare_digest(given.encode("latin-1", "replace"), token.encode()):
        return
    if given is None:
        raise ProblemError(401, "unauthorized", "Authentication required",
                           "this route needs Authorization: Bearer <token> (the service's PDIMPACT_TOKEN)",
                           headers={"WWW-Authenticate": 'Bearer realm="pdimpact"'})
    raise ProblemError(401, "unauthorized", "Authentication required", "the bearer token is not this service's",
                       headers={"WWW-Authenticate": 'Bearer realm="pdimpact", error="invalid_token"'})


def client_of(request: Request) -> str:
    """The identity the per-client queue cap counts by: the remote address, or what a trusted
    proxy (PDIMPACT_FORWARDED_ALLOW_IPS) forwarded; always a valid address in its normal form,
    so garbage from a proxy counts as the proxy itself."""
    for peer in (request.client, request.scope.get(PEER)):
        host = peer[0] if peer else None
        if host is None:
            continue
        try:
            return str(ipaddress.ip_address(host))
        except (TypeError, ValueError):
            continue
    return "0.0.0.0"  # no address at all (a test transport): one shared key


WRITE = [Depends(require_token)]  # dependencies= of every route that creates, cancels or deletes
CHANGE = [Depends(require_write_intent)]  # and of cancel and delete, whose requests have no JSON body
# the header as OpenAPI documents it (required for a request without a JSON body, which these are)
WRITE_HEADER_PARAM = {"parameters": [{"name": WRITE_HEADER, "in": "header", "required": True,
                                      "schema": {"type": "string", "minLength": 1, "pattern": r"^[\x21-\x7e]+$"},
                                      "description": "any value: proves the request is not a cross-site one "
                                                     "(or send a JSON body, or Authorization)"}]}

# documented answers of the write routes, for OpenAPI (responses=)
Responses = dict[int | str, dict[str, Any]]  # FastAPI's responses=
PROBLEM: dict[str, Any] = {"content": {"application/problem+json": {"schema": {"type": "object"}}}}
WRITE_RESPONSES: Responses = {401: {"description": "no or wrong bearer token (PDIMPACT_TOKEN set)", **PROBLEM},
                   415: {"description": "not JSON", **PROBLEM}}
CHANGE_RESPONSES: Responses = {**WRITE_RESPONSES, 400: {"description": "no X-Requested-With, JSON body or Authorization",
                                             **PROBLEM}}
