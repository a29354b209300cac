"""Jobs: submit, list, read, cancel, delete."""
from __future__ import annotations

import json
from typing import Literal
from urllib.parse import urlencode

from fastapi import APIRouter, Depends, Header, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, Response

from ...intake.scene_request import MAX_LABEL, request_schema
from ...intake.submit import scene_estimate, submit
from ...jobs.database import STATUSES, TERMINAL
from ...jobs.groups import cancellable
from ...problems import ProblemError
from ...results.files import remove_job_files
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
    require_json,
)
from ..columns import labels, units
from ..deps import SettingsDep, StoreDep, WaitingDep, WaitingManyDep
from ..lookup import load_job
from ..views import view

router = APIRouter()


def _reject_constant(name: str):
    raise ValueError(f"{name} is not valid JSON")


class _DuplicateKey(Exception):  # not a ValueError: that is malformed JSON (400)
    def __init__(self, key: str):
        self.key = key


def _unique_keys(pairs: list) -> dict:
    """A JSON object whose keys are unique: json keeps the last of a repeated key silently
    (`"preset":"standard","preset":"tiny"` would run tiny)."""
    out = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


MAX_OFFSET = 1_000_000_000  # far past any real listing; larger values would overflow SQLite's integers
KEY_PATTERN = r"^[\x21-\x7e]([\x20-\x7e]*[\x21-\x7e])?$"  # printable ASCII, not blank, no edge spaces
NOT_FOUND: Responses = {404: {"description": "no such job", **PROBLEM}}
CONFLICT: Responses = {409: {"description": "not in a state that allows this", **PROBLEM}}


@router.post("/jobs", status_code=202, summary="Submit a simulation job", dependencies=WRITE,
             responses={**WRITE_RESPONSES, 400: {"description": "malformed JSON", **PROBLEM},
                        413: {"description": "body too large", **PROBLEM},
                        422: {"description": "invalid scene or over a limit", **PROBLEM},
                        429: {"description": "queue full (Retry-After)", **PROBLEM}},
             openapi_extra={"requestBody": {"required": True, "content": {
                 "application/json": {"schema": request_schema()}}}})
async def post_job(request: Request, settings: SettingsDep, store: StoreDep, waiting: WaitingDep,
                   idempotency_key: str | None = Header(None, min_length=1, max_length=255, pattern=KEY_PATTERN,
                                                           description="makes retries safe")):
    body = await json_body(request)
    priced: dict = {}
    job, replayed = await run_in_threadpool(submit, store, settings, body, idempotency_key,
                                          client_of(request), priced)
    headers = {"Location": f"/jobs/{job['id']}"}
    if replayed:
        headers["Idempotent-Replayed"] = "true"
    shown = await run_in_threadpool(view, store, job, True, waiting)
    shown["estimate"] = priced["estimate"]  # the 202 only: what the run will cost, before it runs
    return JSONResponse(shown, status_code=202, headers=headers)


async def json_body(request: Request):
    require_json(request)
    raw = await request.body()
    try:
        return json.loads(raw, parse_constant=_reject_constant, object_pairs_hook=_unique_keys)
    except _DuplicateKey as e:
        key = e.key[:100]
        msg = f"{key} is given more than once in the same JSON object; give each field once"
        raise ProblemError(422, "invalid-scene", "Invalid scene", msg,
                           errors=[{"field": key, "message": msg, "allowed": "one value"}]) from None
    except (ValueError, RecursionError) as e:
        detail = f"the body is not valid JSON: {e}" if isinstance(e, json.JSONDecodeError) \
            else "the body is not valid JSON"
        raise ProblemError(400, "malformed-json", "Malformed JSON", detail) from None


@router.post("/estimate", summary="What a job would cost, without queueing it",
             responses={400: {"description": "malformed JSON", **PROBLEM},
                        413: {"description": "body too large", **PROBLEM},
                        415: {"description": "not JSON", **PROBLEM},
                        422: {"description": "invalid scene or over a limit", **PROBLEM}},
             openapi_extra={"requestBody": {"required": True, "content": {
                 "application/json": {"schema": request_schema()}}}})
async def post_estimate(request: Request, settings: SettingsDep, store: StoreDep) -> dict:
    """The body of POST /jobs; the answer is its `estimate`: points, steps to the expected end and
    to the cap, a wall-time range on this service's workers, and `large` for a scene far beyond
    the presets."""
    body = await json_body(request)
    return {"estimate": await run_in_threadpool(scene_estimate, store, settings, body)}


@router.get("/jobs", summary="List jobs, newest first")
def list_jobs(store: StoreDep, waiting: WaitingManyDep, status: Literal[STATUSES] | None = Query(None),  # type: ignore[valid-type]
              limit: int = Query(50, ge=1, le=500), offset: int = Query(0, ge=0, le=MAX_OFFSET),
              q: str | None = Query(None, min_length=1, max_length=MAX_LABEL,
                                    description="only jobs with this text in their label, id, nose or preset")) -> dict:
    rows, total = store.list(status, limit, offset, q)
    nxt = None
    if offset + len(rows) < total:
        query = {"limit": limit, "offset": offset + limit, **({"status": status} if status else {}),
                 **({"q": q} if q else {})}
        nxt = "/jobs?" + urlencode(query)
    return {"jobs": [view(store, r, with_scene=False, waiting=waiting) for r in rows], "total": total, "limit": limit,
            "offset": offset, "next": nxt}


@router.get("/jobs/{job_id}", summary="One job: status, progress, result or problem", responses=NOT_FOUND)
def get_job(job_id: str, store: StoreDep, waiting: WaitingDep) -> dict:
    return view(store, load_job(store, job_id), waiting=waiting)


@router.get("/jobs/{job_id}/live", summary="A running job's velocity history so far", responses=NOT_FOUND)
def live_velocity(job_id: str, store: StoreDep) -> dict:
    """The projectile's speed at each history row recorded so far (thinned to at most 400 rows),
    written with the worker's heartbeat: v(t) while the job runs. Empty before it starts, for an
    ensemble (see its members) and with the Dask executor (its tasks report progress only); a
    finished job keeps its last rows (its full history: GET /jobs/{id}/velocity)."""
    job = load_job(store, job_id)
    rows = json.loads(job["live"]) if job.get("live") else []
    return {"job_id": job_id, "status": view(store, job, with_scene=False)["status"],
            "units": units("time", "velocity"), "labels": labels("time", "velocity"),
            "time": [r[0] for r in rows], "velocity": [r[1] for r in rows]}


def _path_of(kind: str, record_id: str) -> str:
    """The route of a record: a sweep's under /sweeps, any other (an ensemble, a job) under /jobs."""
    return f"/sweeps/{record_id}" if kind == "sweep" else f"/jobs/{record_id}"


def _whole_group(store, job: dict, action: str) -> None:
    """A member of an ensemble or a sweep is cancelled or deleted only with its group: one member
    gone would change the group's answer (its mean, its curve) behind the back of whoever read it."""
    group = job.get("parent")
    if group:
        parent = store.get(group)
        kind = (parent or {}).get("kind") or "ensemble"
        where = _path_of(kind, group)
        raise ProblemError(409, "job-in-group", "Job belongs to a group",
                           f"job {job['id']} is a member of {kind} {group}: {action} the {kind} "
                           f"({where}), which acts on all its members", group=group,
                           links={"group": where})


@router.post("/jobs/{job_id}/cancel", summary="Cancel a queued or running job",
             dependencies=[*WRITE, Depends(json_or_no_body), *CHANGE], openapi_extra=WRITE_HEADER_PARAM,
             responses={**CHANGE_RESPONSES, **NOT_FOUND, **CONFLICT, 202: {"description": "cancel requested"}})
def cancel_job(job_id: str, store: StoreDep):
    job = load_job(store, job_id)
    _whole_group(store, job, "cancel")
    shown = view(store, job)
    if not cancellable(shown["status"], store.members(job_id) if job.get("kind") == "ensemble" else []):
        raise ProblemError(409, "job-finished", "Job already finished",
                           f"job {job_id} already {shown['status']}", job_status=shown["status"])
    if job.get("kind") == "ensemble":  # cancel every member that has not finished
        store.cancel_members(job_id)
    else:
        store.request_cancel(job_id)
    shown = view(store, load_job(store, job_id))
    # 202 while the worker has yet to stop it between chunks of steps; 200 once cancelled
    return JSONResponse(shown, status_code=200 if shown["status"] == "cancelled" else 202)


@router.delete("/jobs/{job_id}", status_code=204, summary="Delete a finished job and its files",
               dependencies=[*WRITE, *CHANGE], openapi_extra=WRITE_HEADER_PARAM,
               responses={401: WRITE_RESPONSES[401], 400: CHANGE_RESPONSES[400], **NOT_FOUND, **CONFLICT})
def delete_job(job_id: str, settings: SettingsDep, store: StoreDep):
    job = load_job(store, job_id)
    _whole_group(store, job, "delete")
    return delete_finished(settings, store, "job", job_id, job.get("members") or [], view(store, job)["status"])


def delete_finished(settings, store, noun: str, record_id: str, members: list, status: str) -> Response:
    """Delete a finished job or group with its members and their files (204), or 409 `{noun}-active`
    while it is queued or running."""
    if status not in TERMINAL or store.delete(record_id, members) is None:
        open_members = [m for m in store.members(record_id) if m["status"] not in TERMINAL]
        stopping = status in TERMINAL and open_members and all(m["cancel_requested"] for m in open_members)
        where = _path_of(noun, record_id)
        how = ("members of it are still stopping; delete it once they have" if stopping else
               f"cancel it first (POST {where}/cancel), then delete it")
        raise ProblemError(409, f"{noun}-active", f"{noun.capitalize()} not finished",
                           f"{noun} {record_id} is {status}: {how}", job_status=status)
    for jid in [record_id, *members]:
        remove_job_files(settings.results_dir, jid)
    return Response(status_code=204)
