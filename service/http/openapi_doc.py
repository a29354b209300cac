"""The OpenAPI schema told the answers every route can give, not only its success.

Some problems come from layers every route shares, not from the route's own code: the Host
allow-list (400), the store's busy timeout (503 with Retry-After), request validation (422, which
this service answers as application/problem+json, not FastAPI's application/json), the job lookup
(404 for an unknown id) and the result lookup (409 not succeeded or an ensemble, 410 file missing
or corrupt: service.http.lookup.finished_job). They are added here, in one place, by the same rules
that produce them, so a new route is documented as soon as it uses them.
"""
from __future__ import annotations

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from ..problems import PROBLEM_JSON

PROBLEM_SCHEMA = {
    "type": "object", "required": ["type", "title", "status"],
    "properties": {"type": {"type": "string"}, "title": {"type": "string"}, "status": {"type": "integer"},
                   "detail": {"type": "string"}, "instance": {"type": "string"}},
    "additionalProperties": True,  # extension members: errors, limit, job_id, ...
}
_REF = {"$ref": "#/components/schemas/Problem"}
RETRY_AFTER = {"Retry-After": {"description": "seconds to wait before retrying", "schema": {"type": "string"}}}


def _problem(description: str, headers: dict | None = None) -> dict:
    out = {"description": description, "content": {PROBLEM_JSON: {"schema": _REF}}}
    if headers:
        out["headers"] = headers
    return out


def _is_result_route(path: str) -> bool:
    """Routes that read a succeeded job's result (service.http.lookup.finished_job); the events stream
    and the job itself answer for any status."""
    return path.startswith("/jobs/{job_id}/") and not path.endswith(("/events", "/cancel"))


def document(schema: dict) -> dict:
    schema.setdefault("components", {}).setdefault("schemas", {})["Problem"] = PROBLEM_SCHEMA
    for path, ops in schema.get("paths", {}).items():
        for method, op in ops.items():
            answers = op.setdefault("responses", {})
            if "422" in answers:  # FastAPI documents its own 422 body; ours is a problem
                answers["422"] = _problem(answers["422"].get("description") or "invalid request")
            answers.setdefault("400", _problem("Host header not allowed (PDIMPACT_ALLOWED_HOSTS), or malformed"))
            answers.setdefault("503", _problem("the job store is busy or unwritable; retry", RETRY_AFTER))
            if "{job_id}" in path:
                answers.setdefault("404", _problem("no such job"))
            if method == "get" and _is_result_route(path):
                answers.setdefault("409", _problem("the job has not succeeded, or is an ensemble (no fields)"))
                answers.setdefault("410", _problem("the result file is missing or corrupt; submit the scene again"))
    return schema


def install(app: FastAPI) -> None:
    def openapi() -> dict:
        if app.openapi_schema is None:
            app.openapi_schema = document(get_openapi(title=app.title, version=app.version,
                                                      description=app.description, routes=app.routes))
        return app.openapi_schema
    app.openapi = openapi  # type: ignore[method-assign]  # FastAPI's documented way to extend the schema
