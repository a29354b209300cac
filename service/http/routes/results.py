"""What a succeeded job offers: residual velocity, time series, figures (PNG and SVG: velocity,
energy ledger, damage snapshots), the HDF5/XDMF files.

These read HDF5 or render with matplotlib, so they are plain `def`: FastAPI runs them in its
thread pool, off the event loop.
"""
from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Header, Query
from fastapi.responses import FileResponse, PlainTextResponse, Response

from engine.columns import LEDGER_TERMS, LEDGER_UNIT
from engine.io.hdf5 import read_history, snapshot_times, xdmf_path

from ...problems import ProblemError
from ...results.render import DPI_RANGE, MEDIA_TYPES, SCHEMES, WIDTH_IN, Options
from ..columns import labels, units
from ..deps import FiguresDep, StoreDep
from ..lookup import finished_job, load_job, reading
from ..views import view

router = APIRouter()


def figure_options(
        width_in: float | None = Query(None, ge=WIDTH_IN[0], le=WIDTH_IN[1],
                                       description="figure width, inches (the height keeps the aspect); "
                                                   "default: the fixed pixel size"),
        dpi: int | None = Query(None, ge=DPI_RANGE[0], le=DPI_RANGE[1],
                                description="resolution, dots per inch (PNG pixels; the rasters inside an SVG)"),
        scheme: Literal[SCHEMES] = Query("light", description="colours: light, or dark as the lab page's dark mode"),  # type: ignore[valid-type]
) -> Options:
    return Options(width_in, dpi, scheme)


FigureOptions = Annotated[Options, Depends(figure_options)]


def prefers_text(accept: str) -> bool:
    """True when Accept ranks text/plain above application/json (q-values; */* favours JSON)."""
    def q_of(target: str) -> float:
        best = 0.0
        for part in accept.split(","):
            fields = [f.strip() for f in part.split(";")]
            media, q = fields[0].lower(), 1.0
            for f in fields[1:]:
                if f.startswith("q="):
                    try:
                        q = float(f[2:])
                    except ValueError:
                        q = 0.0
            t, _, s = target.partition("/")
            if media in (target, f"{t}/*", "*/*"):
                # an exact match outranks a wildcard at the same q
                best = max(best, q + (0.001 if media == target else 0.0))
        return best

    return q_of("text/plain") > q_of("application/json")


def _image(data: bytes, fmt: str) -> Response:
    return Response(data, media_type=MEDIA_TYPES[fmt], headers={"Cache-Control": "public, max-age=86400"})


def _figure(store, figures, job_id: str, kind: str, fmt: str, options: Options) -> Response:
    """A whole-run figure (velocity, energy), rendered once (per options) into the job's folder."""
    job = finished_job(store, job_id)
    with reading(store, job_id):
        return _image(figures.get(job["id"], f"{kind}.{fmt}", kind, job["result_path"], None, options), fmt)


def _snapshot(store, figures, job_id: str, k: str, fmt: str, options: Options) -> Response:
    if not (k.isascii() and k.isdigit() and len(k) <= 9):  # not "²" (isdigit), nor 5000 digits (int() refuses)
        raise ProblemError(404, "snapshot-not-found", "Snapshot not found",
                           f"snapshot {k[:20]!r} does not exist: the index is a number 0, 1, ...")
    job = finished_job(store, job_id)
    with reading(store, job_id):
        n = len(snapshot_times(job["result_path"]))
    if int(k) >= n:
        raise ProblemError(404, "snapshot-not-found", "Snapshot not found",
                           f"snapshot {k[:20]!r} does not exist; this job has snapshots 0..{n - 1}")
    i = int(k)
    with reading(store, job_id):
        return _image(figures.get(job["id"], f"snapshot-{i}.{fmt}", "snapshot", job["result_path"], i, options), fmt)


def _media(fmt: str) -> dict:
    return {200: {"content": {MEDIA_TYPES[fmt]: {}}}}


@router.get("/jobs/{job_id}/residual-velocity", summary="Residual velocity (JSON, or text/plain for curl)",
            responses={200: {"content": {"text/plain": {"example": "139.75\n"}}}})
def residual_velocity(job_id: str, store: StoreDep, accept: str = Header("application/json")):
    job = load_job(store, job_id)
    if job.get("kind") == "ensemble":
        shown = view(store, job)
        if shown["status"] != "succeeded":
            raise ProblemError(409, "job-not-succeeded", "No result",
                               f"ensemble {job_id} is {shown['status']}; results exist only once every member "
                               f"succeeded", job_status=shown["status"])
        r = shown["result"]
    else:
        r = finished_job(store, job_id)["result"]
    if prefers_text(accept):  # an undecided run says so after the number (an upper bound)
        flag = "" if r.get("decided", True) else " undecided"
        return PlainTextResponse(f"{r['residual_velocity']!r}{flag}\n")
    return {"residual_velocity": r["residual_velocity"], "unit": "m/s", "perforated": r["perforated"],
            "uncertainty": r.get("residual_velocity_uncertainty"), "decided": r.get("decided", True),
            "outcome": r["outcome"]}


SERIES = ("time", "velocity", "tip_z", "contact_force")  # the history columns GET /jobs/{id}/velocity has as arrays


@router.get("/jobs/{job_id}/velocity", summary="Time series: velocity, contact force, energies")
def velocity(job_id: str, store: StoreDep) -> dict:
    job = finished_job(store, job_id)
    with reading(store, job_id):
        _, h = read_history(job["result_path"])
    return {
        "job_id": job_id,
        "units": {**units(*SERIES), "energies": LEDGER_UNIT, **units("balance_error")},
        # each column's label (engine.columns), the ledger's terms too: the page's axes and legends
        "labels": labels(*SERIES, *LEDGER_TERMS, "balance_error"),
        **{k: h[k].tolist() for k in SERIES},
        "energies": {k: h[k].tolist() for k in LEDGER_TERMS if k in h},  # the engine's order
        "balance_error": h["balance_error"].tolist() if "balance_error" in h else None,
    }


@router.get("/jobs/{job_id}/velocity.png", summary="Velocity and contact force plot",
            response_class=Response, responses=_media("png"))
def velocity_png(job_id: str, store: StoreDep, figures: FiguresDep, options: FigureOptions):
    return _figure(store, figures, job_id, "velocity", "png", options)


@router.get("/jobs/{job_id}/velocity.svg", summary="Velocity and contact force plot (SVG)",
            response_class=Response, responses=_media("svg"))
def velocity_svg(job_id: str, store: StoreDep, figures: FiguresDep, options: FigureOptions):
    return _figure(store, figures, job_id, "velocity", "svg", options)


@router.get("/jobs/{job_id}/energy.png", summary="Energy ledger plot: what the sheet took, stacked",
            response_class=Response, responses=_media("png"))
def energy_png(job_id: str, store: StoreDep, figures: FiguresDep, options: FigureOptions):
    return _figure(store, figures, job_id, "energy", "png", options)


@router.get("/jobs/{job_id}/energy.svg", summary="Energy ledger plot (SVG)",
            response_class=Response, responses=_media("svg"))
def energy_svg(job_id: str, store: StoreDep, figures: FiguresDep, options: FigureOptions):
    return _figure(store, figures, job_id, "energy", "svg", options)


@router.get("/jobs/{job_id}/snapshots", summary="Damage snapshot times")
def snapshots(job_id: str, store: StoreDep) -> dict:
    job = finished_job(store, job_id)
    with reading(store, job_id):
        times = snapshot_times(job["result_path"])
    return {"job_id": job_id, "unit": "s", "snapshots": [
        {"index": k, "time": t, "png": f"/jobs/{job_id}/snapshots/{k}.png", "svg": f"/jobs/{job_id}/snapshots/{k}.svg"}
        for k, t in enumerate(times)]}


@router.get("/jobs/{job_id}/snapshots/{k}.png", summary="Damage at snapshot k: top view and section",
            response_class=Response, responses=_media("png"))
def snapshot_png(job_id: str, k: str, store: StoreDep, figures: FiguresDep, options: FigureOptions):
    return _snapshot(store, figures, job_id, k, "png", options)


@router.get("/jobs/{job_id}/snapshots/{k}.svg", summary="Damage at snapshot k: top view and section (SVG)",
            response_class=Response, responses=_media("svg"))
def snapshot_svg(job_id: str, k: str, store: StoreDep, figures: FiguresDep, options: FigureOptions):
    return _snapshot(store, figures, job_id, k, "svg", options)


@router.get("/jobs/{job_id}/result.h5", summary="Fields as HDF5", response_class=FileResponse)
def result_h5(job_id: str, store: StoreDep):
    job = finished_job(store, job_id, full=True)  # the download is checked against its sha256
    return FileResponse(job["result_path"], media_type="application/x-hdf5", filename=f"{job_id}.h5")


@router.get("/jobs/{job_id}/result.xdmf", summary="XDMF sidecar (open with result.h5 in ParaView)",
            response_class=FileResponse)
def result_xdmf(job_id: str, store: StoreDep):
    job = finished_job(store, job_id)
    path = xdmf_path(job["result_path"])
    if not path.exists():
        raise ProblemError(410, "result-missing", "Result file missing", "the XDMF sidecar is gone")
    return FileResponse(path, media_type="application/xml", filename=f"{job_id}.xdmf")
