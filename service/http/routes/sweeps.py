"""Sweeps: submit, list, read (the curve so far), the curve as PNG, SVG and CSV, cancel, delete.

A sweep is one record (kind 'sweep', service.jobs.sweeps) over member jobs, one per run: ordinary
jobs (cached, cancellable, run on the local pool or on Dask) that count against the queue caps; a
refining sweep adds members round by round, through the same queue.
"""
from __future__ import annotations

from typing import Literal
from urllib.parse import urlencode

from fastapi import APIRouter, Depends, Header, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, Response

from engine.sweep import csv_text

from ...intake.scene_request import MAX_LABEL
from ...intake.sweeps import request_schema, submit_sweep
from ...jobs.database import STATUSES
from ...jobs.groups import cancellable
from ...problems import ProblemError
from ...results.render import MEDIA_TYPES
from ..access import (
    CHANGE,
    CHANGE_RESPONSES,
    PROBLEM,
    WRITE,
    WRITE_HEADER_PARAM,
    WRITE_RESPONSES,
    Responses,
    client_of,
    json_or_no_body,
)
from ..deps import FiguresDep, SettingsDep, StoreDep, WaitingDep, WaitingManyDep
from ..lookup import load_sweep
from ..views import sweep_of, sweep_summary, sweep_view
from .jobs import KEY_PATTERN, MAX_OFFSET, delete_finished, json_body

router = APIRouter()

NOT_FOUND: Responses = {404: {"description": "no such sweep", **PROBLEM}}
CONFLICT: Responses = {409: {"description": "not in a state that allows this", **PROBLEM}}


@router.post("/sweeps", status_code=202, summary="Submit a ballistic sweep: noses x speeds, each point a job",
             dependencies=WRITE,
             responses={**WRITE_RESPONSES, 400: {"description": "malformed JSON", **PROBLEM},
                        413: {"description": "body too large", **PROBLEM},
                        422: {"description": "invalid sweep, or over a limit or a queue cap", **PROBLEM},
                        429: {"description": "queue full (Retry-After)", **PROBLEM}},
             openapi_extra={"requestBody": {"required": True, "content": {
                 "application/json": {"schema": request_schema()}}}})
async def post_sweep(request: Request, settings: SettingsDep, store: StoreDep, waiting: WaitingDep,
                     idempotency_key: str | None = Header(None, min_length=1, max_length=255, pattern=KEY_PATTERN,
                                                             description="makes retries safe")):
    """Every nose at every speed, one job per run (an ensemble of `ensemble` lattice registrations
    per point when given); GET /sweeps/{id} shows the curve as members finish."""
    body = await json_body(request)
    row, replayed = await run_in_threadpool(submit_sweep, store, settings, body, idempotency_key,
                                            client_of(request))
    headers = {"Location": f"/sweeps/{row['id']}"}
    if replayed:
        headers["Idempotent-Replayed"] = "true"
    shown = await run_in_threadpool(_read, store, row, waiting)
    return JSONResponse(shown, status_code=202, headers=headers)


def _read(store, row: dict, waiting=None) -> dict:
    row, members = sweep_of(store, row)
    return sweep_view(row, members, waiting)[0]


@router.get("/sweeps", summary="List sweeps, newest first")
def list_sweeps(store: StoreDep, waiting: WaitingManyDep,
                status: Literal[STATUSES] | None = Query(None),  # type: ignore[valid-type]
                limit: int = Query(50, ge=1, le=500), offset: int = Query(0, ge=0, le=MAX_OFFSET),
                q: str | None = Query(None, min_length=1, max_length=MAX_LABEL,
                                      description="only sweeps with this text in their label, id or preset")) -> dict:
    """Each sweep's status, progress and plan (no curve: GET /sweeps/{id}). status filters on the
    stored status (a running sweep is stored as queued until its last member ends)."""
    rows, total = store.list(status, limit, offset, q, sweeps=True)
    nxt = None
    if offset + len(rows) < total:
        query = {"limit": limit, "offset": offset + limit, **({"status": status} if status else {}),
                 **({"q": q} if q else {})}
        nxt = "/sweeps?" + urlencode(query)
    out = []
    for r in rows:
        r, members = sweep_of(store, r)
        out.append(sweep_summary(r, members, waiting))
    return {"sweeps": out, "total": total, "limit": limit, "offset": offset, "next": nxt}


@router.get("/sweeps/{sweep_id}", summary="One sweep: status, progress, the curve per nose so far",
            responses=NOT_FOUND)
def get_sweep(sweep_id: str, store: StoreDep, waiting: WaitingDep) -> dict:
    return _read(store, load_sweep(store, sweep_id), waiting)


def _doc(store, sweep_id: str) -> tuple[dict, dict, bool]:
    row, members = sweep_of(store, load_sweep(store, sweep_id))
    return sweep_view(row, members)


def _figure(store, figures, sweep_id: str, fmt: str) -> Response:
    shown, doc, final = _doc(store, sweep_id)
    data = figures.curve(shown["id"], fmt, doc, final)
    # a final curve never changes; a partial one does with every member that ends
    cache = "public, max-age=86400" if final else "no-cache"
    return Response(data, media_type=MEDIA_TYPES[fmt], headers={"Cache-Control": cache})


@router.get("/sweeps/{sweep_id}/curve.png", summary="The ballistic curve (PNG): v_r against v_i, fit, V50, P(perforation)",
            response_class=Response, responses={**NOT_FOUND, 200: {"content": {"image/png": {}}}})
def curve_png(sweep_id: str, store: StoreDep, figures: FiguresDep):
    return _figure(store, figures, sweep_id, "png")


@router.get("/sweeps/{sweep_id}/curve.svg", summary="The ballistic curve (SVG)",
            response_class=Response, responses={**NOT_FOUND, 200: {"content": {"image/svg+xml": {}}}})
def curve_svg(sweep_id: str, store: StoreDep, figures: FiguresDep):
    return _figure(store, figures, sweep_id, "svg")


@router.get("/sweeps/{sweep_id}/curve.csv", summary="The curve as CSV: one row per nose and speed",
            response_class=Response, responses={**NOT_FOUND, 200: {"content": {"text/csv": {}}}})
def curve_csv(sweep_id: str, store: StoreDep):
    """The columns of `pdimpact sweep --out` (docs/ballistics.md); rows for the points done so far."""
    shown, doc, final = _doc(store, sweep_id)
    return Response(csv_text(doc), media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": f'attachment; filename="sweep-{shown["id"]}.csv"',
                             "Cache-Control": "public, max-age=86400" if final else "no-cache"})


@router.post("/sweeps/{sweep_id}/cancel", summary="Cancel a sweep: every member not yet ended",
             dependencies=[*WRITE, Depends(json_or_no_body), *CHANGE], openapi_extra=WRITE_HEADER_PARAM,
             responses={**CHANGE_RESPONSES, **NOT_FOUND, **CONFLICT, 202: {"description": "cancel requested"}})
def cancel_sweep(sweep_id: str, store: StoreDep):
    """Queued members are cancelled at once, running ones stop within about a second; members that
    succeeded stay (the curve keeps their points). 200 once the sweep is cancelled, else 202. A
    sweep that failed (one member failed) while others still run can be cancelled: they stop."""
    row, members = sweep_of(store, load_sweep(store, sweep_id))
    shown = sweep_summary(row, members)
    if not cancellable(shown["status"], members):
        raise ProblemError(409, "sweep-finished", "Sweep already finished",
                           f"sweep {sweep_id} already {shown['status']}", job_status=shown["status"])
    store.cancel_members(sweep_id)
    shown = _read(store, load_sweep(store, sweep_id))
    return JSONResponse(shown, status_code=200 if shown["status"] == "cancelled" else 202)


@router.delete("/sweeps/{sweep_id}", status_code=204, summary="Delete a finished sweep with its members and files",
               dependencies=[*WRITE, *CHANGE], openapi_extra=WRITE_HEADER_PARAM,
               responses={401: WRITE_RESPONSES[401], 400: CHANGE_RESPONSES[400], **NOT_FOUND, **CONFLICT})
def delete_sweep(sweep_id: str, settings: SettingsDep, store: StoreDep):
    """As a finished ensemble: 409 while any member is queued or running (cancel it first)."""
    row, members = sweep_of(store, load_sweep(store, sweep_id))
    return delete_finished(settings, store, "sweep", sweep_id, row.get("members") or [],
                           sweep_summary(row, members)["status"])
