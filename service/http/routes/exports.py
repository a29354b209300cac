"""A succeeded job's history as CSV: every column the HDF5 file holds, units in the header.

Plain `def`: it reads HDF5, so FastAPI runs it in its thread pool. The job and its file are checked
by service.http.lookup, as for every other result route (404, 409, 410)."""
from __future__ import annotations

import csv
import io

from fastapi import APIRouter
from fastapi.responses import Response

from engine.columns import HISTORY_FIELDS, HISTORY_UNITS
from engine.io.hdf5 import read_history

from ..deps import StoreDep
from ..lookup import finished_job, reading

router = APIRouter()


def column_order(names) -> list:
    """The engine's order first, then any other column by name."""
    known = [k for k in HISTORY_FIELDS if k in names]
    return known + sorted(set(names) - set(known))


def history_csv(history: dict) -> str:
    """Header `name [unit]` (the engine's units, engine.columns: SI, "-" dimensionless, "1" a count;
    "?" for a column the engine does not know), then one row per history sample; floats as repr
    (round-trips exactly)."""
    names = column_order(history)
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow([f"{k} [{HISTORY_UNITS.get(k, '?')}]" for k in names])
    for row in zip(*(history[k].tolist() for k in names)):
        w.writerow([repr(float(x)) for x in row])
    return out.getvalue()


@router.get("/jobs/{job_id}/history.csv", summary="Time series as CSV: every history column, units in the header",
            response_class=Response, responses={200: {"content": {"text/csv": {"example": "time [s],velocity [m/s]\n"}}}})
def history_csv_route(job_id: str, store: StoreDep):
    job = finished_job(store, job_id)
    with reading(store, job_id):
        _, h = read_history(job["result_path"])
    return Response(history_csv(h), media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": f'attachment; filename="{job_id}-history.csv"'})
