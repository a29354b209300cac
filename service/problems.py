"""RFC 9457 problem details (application/problem+json): the format, with no web imports.

Problem types are tag URIs (`tag:pdimpact,2025:<name>`, listed in docs/service.md); plain HTTP
errors use `about:blank` with the status phrase as title, as RFC 9457 §4.2.1 suggests. Workers
record failures in this format too, so it must not pull FastAPI into their processes; the HTTP
side (responses, exception handlers) is service.http.errors.
"""
from __future__ import annotations

import re
from http import HTTPStatus
from typing import overload

PROBLEM_JSON = "application/problem+json"
TYPE_PREFIX = "tag:pdimpact,2025:"


def problem_dict(status: int, kind: str | None, title: str | None = None, detail: str | None = None,
                 **extra) -> dict:
    """A problem object; kind None means about:blank with the standard status phrase."""
    phrase = HTTPStatus(status).phrase
    out = {"type": TYPE_PREFIX + kind if kind else "about:blank", "title": title or phrase, "status": status}
    if detail:
        out["detail"] = detail
    out.update({k: v for k, v in extra.items() if v is not None})
    return out


# an absolute path in a message (an OS or HDF5 error's file name): public details show its last part
_ABS_PATH = re.compile(r"(?<![\w.~/-])/(?!(?:jobs|static|docs|openapi|health|presets|scene-fields)\b)"
                       r"(?:[^\s'\"(),;/]+/)+([^\s'\"(),;/]*)")  # the service's own routes are not files


def public_text(text: str) -> str:
    """text without absolute paths (each becomes its last part): details are public, the data
    folder's location is not anyone's business; the log keeps the full message."""
    return _ABS_PATH.sub(lambda m: m.group(1) or "<folder>", text)


@overload
def public_problem(problem: dict) -> dict: ...
@overload
def public_problem(problem: None) -> None: ...
def public_problem(problem: dict | None) -> dict | None:
    if not problem or not isinstance(problem.get("detail"), str):
        return problem
    return {**problem, "detail": public_text(problem["detail"])}


class ProblemError(Exception):
    """Raise from a route to answer with a problem; headers e.g. Allow or Retry-After."""

    def __init__(self, status: int, kind: str | None = None, title: str | None = None,
                 detail: str | None = None, headers: dict | None = None, **extra):
        super().__init__(detail or title or str(status))
        self.status, self.headers = status, headers or {}
        self.body = problem_dict(status, kind, title, detail, **extra)
