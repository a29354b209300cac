"""GET /jobs/{id}/events: a job's progress as Server-Sent Events, ending when the job does."""
from __future__ import annotations

import asyncio
import json
import sqlite3

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import StreamingResponse

from ...jobs.database import TERMINAL
from ..deps import StoreDep, WaitingDep
from ..lookup import load_job
from ..views import view

SSE_POLL_S = 0.5         # how often the stream looks at the record
SSE_KEEPALIVE_S = 15.0   # comment line so proxies keep the stream open
SSE_MAX_S = 3600.0       # a client reconnects after this (EventSource does so by itself)

router = APIRouter()


@router.get("/jobs/{job_id}/events", summary="Progress as Server-Sent Events (ends when the job does)",
            response_class=StreamingResponse)
async def job_events(job_id: str, request: Request, store: StoreDep, waiting: WaitingDep):
    job = await run_in_threadpool(load_job, store, job_id)

    async def stream():
        yield "retry: 2000\n\n"
        last, quiet, t = None, 0.0, 0.0
        row = job
        while t < SSE_MAX_S:
            data = await run_in_threadpool(view, store, row, False, waiting)
            state = (data["status"], data["progress"], data["simulated_time"])
            if state != last:
                last, quiet = state, 0.0
                kind = "end" if data["status"] in TERMINAL else "progress"
                yield f"event: {kind}\nid: {row['updated_at']}\ndata: {json.dumps(data)}\n\n"
                if kind == "end":
                    return
            elif quiet >= SSE_KEEPALIVE_S:
                quiet = 0.0
                yield ": keep-alive\n\n"
            server = getattr(request.app.state, "server", None)  # set by service.http.server: ends streams at shutdown
            if await request.is_disconnected() or (server is not None and server.should_exit):
                return
            await asyncio.sleep(SSE_POLL_S)
            quiet += SSE_POLL_S
            t += SSE_POLL_S
            try:
                fresh = await run_in_threadpool(store.get, job_id)
            except sqlite3.OperationalError:  # a busy store: keep the last state, look again later
                continue
            if fresh is None:  # deleted meanwhile
                yield "event: end\ndata: null\n\n"
                return
            row = fresh

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
