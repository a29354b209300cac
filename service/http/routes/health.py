"""GET /health: engine version, executor, queue counts, workers, limits, disk, and whether the
service is `ok` or `degraded` (with the causes).

Always 200 while the process answers: a degraded service still serves results and job records,
so a load balancer should keep routing to it; clients read `status` and `causes`. Causes:
`low-disk` (free space in the data folder below min_free_bytes: POST /jobs answers 507, workers
claim nothing), `store-errors` (SQLite refused recently: locked past the busy timeout, full, I/O),
`supervisor-errors` (the executor's supervisor hit errors and is retrying), `workers-down` (worker
processes dead, not yet respawned), `supervisor-stopped` (the pool's thread is gone); with Dask,
`dask-unreachable` (no connection to the scheduler) and `dask-no-workers` (none connected).
`workers` is the executor's status (service.execution): the local pool's processes, or the Dask
scheduler's workers. `admission` gives the queue caps (429 past them) and `access` whether writes
need a token.
"""
from __future__ import annotations

import shutil
from typing import Any

from fastapi import APIRouter

import engine
from engine.scene import MIN_DT_FRACTION

from ...config import Settings
from ...faults import FAULTS, RECENT_S
from ...problems import public_text
from ..deps import ExecutorDep, SettingsDep, StoreDep

router = APIRouter()


def _disk(settings: Settings) -> dict[str, Any]:
    try:
        u = shutil.disk_usage(settings.data)
        return {"free_bytes": u.free, "total_bytes": u.total, "min_free_bytes": settings.min_free_bytes}
    except OSError as e:
        return {"free_bytes": None, "total_bytes": None, "min_free_bytes": settings.min_free_bytes,
                "error": public_text(str(e))}


@router.get("/health", summary="Service, queue and worker status; ok or degraded with causes")
def health(settings: SettingsDep, store: StoreDep, executor: ExecutorDep) -> dict:
    causes: list[dict[str, Any]] = []
    disk = _disk(settings)
    free = disk["free_bytes"]
    if free is not None and (free < settings.min_free_bytes or free == 0):
        causes.append({"cause": "low-disk", "detail": f"{free} bytes free in the data folder, below the "
                       f"minimum of {settings.min_free_bytes}: new jobs are refused (507)"})
    try:
        queue = store.counts()
        blocked = store.space_blocked(free - settings.min_free_bytes) if free is not None else None
    except Exception as e:  # a read that fails is a store fault too; /health still answers
        FAULTS.record("store", str(e))
        queue, blocked = None, None
    if blocked is not None:  # a queued job waits: its result would not fit beside the others'
        causes.append({"cause": "no-room-for-results", "detail": f"queued job {blocked['id']} needs about "
                       f"{blocked['need']} bytes for its result and the data folder has room for "
                       f"{max(blocked['room_left'], 0)} (above PDIMPACT_MIN_FREE_BYTES); it waits until space is freed",
                       "job_id": blocked["id"], "need_bytes": blocked["need"],
                       "room_bytes": max(blocked["room_left"], 0)})
    recent = FAULTS.recent()
    for kind, name in (("store", "store-errors"), ("supervisor", "supervisor-errors")):
        if kind in recent:
            f = recent[kind]
            causes.append({"cause": name, "detail": f"{f['count']} error(s) in the last {RECENT_S:.0f} s, "
                           f"last: {f['message']}", "count": f["count"]})
    workers = executor.status()
    causes += executor.causes()
    # public: the OS and SQLite messages in here may name files of the data folder
    causes = [{**c, "detail": public_text(c["detail"])} for c in causes]
    for k in ("last_error", "warm_up"):
        if isinstance(workers.get(k), str):
            workers[k] = public_text(workers[k])
    return {"status": "degraded" if causes else "ok", "causes": causes, "executor": settings.executor,
            "engine_version": engine.__version__, "queue": queue, "workers": workers, "disk": disk,
            "limits": {"max_points": settings.max_points, "max_bonds": settings.max_bonds,
                       "max_end_time": settings.max_end_time,
                       "max_steps": settings.max_steps, "max_snapshot_bytes": settings.max_snapshot_bytes,
                       "min_dt_fraction": MIN_DT_FRACTION, "max_body_bytes": settings.max_body_bytes},
            "admission": {"max_queued": settings.max_queued, "max_queued_per_client": settings.max_queued_per_client,
                          "queued": queue["queued"] if queue else None},
            # whether writes need a bearer token (never the token itself) and which Host names are served
            "access": {"token_required": settings.token is not None,
                       "allowed_hosts": sorted(settings.hosts)}}
