"""POST /sweeps bodies -> a checked engine.sweep.Plan, then a sweep record and its member jobs.

The plan is the engine's (engine.sweep.Plan.check: the noses, the speeds the discretisation
allows, members per point, the run cap), so the HTTP API and `pdimpact sweep` accept the same
sweeps; every point's scene is also held to the service's limits as a POST /jobs scene is. The
members are ordinary jobs (cached, cancellable, run by whichever executor runs the service) and
count against the queue caps: a sweep that alone is larger than a cap is 422 naming the cap. A
refining sweep's budget counts there too (its runs are queued later, round by round, without a
check of their own: service.jobs.sweeps), so refinement never meets a full queue half-way.
"""
from __future__ import annotations

import hashlib
import json
import sqlite3
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator

import engine
from engine.ballistics import LINKS
from engine.ensemble import MAX_MEMBERS
from engine.model import lowest_impact_velocity
from engine.presets import preset as make_preset
from engine.scene import Nose, describe_error
from engine.sweep import (
    DEFAULT_BUDGET,
    DEFAULT_TOLERANCE,
    MAX_SPEED,
    MAX_SWEEP_MEMBERS,
    Plan,
    SweepError,
    parse_velocities,
)

from ..config import Settings
from ..faults import check_space, insufficient_storage, is_disk_full
from ..jobs.admission import QueueFull
from ..jobs.ids import new_job_id
from ..jobs.store import Store
from ..jobs.sweeps import KIND
from ..problems import ProblemError
from ..results.files import remove_job_files
from .limits import accepted_time_step, check_impact, check_limits, check_run_limits
from .scene_request import (
    LABEL_PATTERN,
    MAX_LABEL,
    PresetName,
    SceneRejected,
    StrictBody,
    _field_errors,
    _strict_section_errors,
)
from .submit import _key_reused, _queue_full, new_record, replayed

DEFAULT_SWEEP_PRESET = "coarse"  # as `pdimpact sweep`
MAX_NOSES = 3
MAX_SPEC = 200  # characters of a velocities string


class SweepRequest(StrictBody):
    """Body of POST /sweeps. Strict at the HTTP edge like POST /jobs (no coercion, no nulls)."""

    noses: list[Nose] = Field(..., min_length=1, max_length=MAX_NOSES,
                              description="projectile noses, each a curve of its own (unique)")
    velocities: list[float] | str = Field(
        ..., description="impact speeds, m/s: a list of numbers, or a string: a range A:B:STEP (A to B inclusive) "
                         "or a list V1,V2,... (as `pdimpact sweep --velocities`)")
    preset: PresetName = Field(DEFAULT_SWEEP_PRESET, description="canonical scene every point starts from")
    plate: dict[str, Any] = Field(default_factory=dict, description="overrides of plate fields")
    material: dict[str, Any] = Field(default_factory=dict, description="overrides of material fields")
    projectile: dict[str, Any] = Field(default_factory=dict,
                                       description="overrides of projectile fields (not nose or impact_velocity: "
                                                   "those are the sweep's)")
    numerics: dict[str, Any] = Field(default_factory=dict, description="overrides of numerics fields")
    ensemble: int = Field(1, ge=1, le=MAX_MEMBERS,
                          description="runs per point: 1 = the scene itself; 2 to 64 = lattice registrations "
                                      "(full plate), every member one shot of V50")
    link: Literal[LINKS] = Field("probit", description="the V50 fit's link function")  # type: ignore[valid-type]
    refine_limit: bool = Field(False, description="after the given speeds ran, add speeds inside each nose's bracket "
                                                  "(bisection, then at V50's estimate) round by round until V50's 95 % "
                                                  "interval is at most `tolerance` wide or `budget` runs were added, "
                                                  "as `pdimpact sweep --refine-limit`")
    tolerance: float = Field(DEFAULT_TOLERANCE, gt=0, le=MAX_SPEED,
                             description=f"with refine_limit: the width of V50's 95 % interval to reach, m/s "
                                         f"(0 < tolerance <= {MAX_SPEED:g})")
    budget: int = Field(None, ge=1, le=MAX_SWEEP_MEMBERS,  # type: ignore[assignment]
                        description=f"with refine_limit: member runs the refinement may add, every nose together "
                                    f"(at least `ensemble`, at most {MAX_SWEEP_MEMBERS} with the given points); "
                                    f"counted with the sweep's first members against the queue caps. Left out: "
                                    f"{DEFAULT_BUDGET} or what the per-client queue cap leaves after the first "
                                    f"members, whichever is smaller (whole points)")
    label: str = Field(None, min_length=1, max_length=MAX_LABEL, pattern=LABEL_PATTERN,  # type: ignore[assignment]
                       description="free text naming the sweep for people")

    @field_validator("noses")
    @classmethod
    def _unique(cls, v: list) -> list:
        if len(set(v)) != len(v):
            raise ValueError("each nose once")
        return v

    @field_validator("velocities")
    @classmethod
    def _speeds(cls, v):
        if isinstance(v, str) and len(v) > MAX_SPEC:
            raise ValueError(f"at most {MAX_SPEC} characters")
        if isinstance(v, list) and not 1 <= len(v) <= MAX_SWEEP_MEMBERS:
            raise ValueError(f"1 to {MAX_SWEEP_MEMBERS} speeds")
        return v


RANGES = {"tolerance": {"gt": 0, "le": MAX_SPEED}, "budget": {"ge": 1, "le": MAX_SWEEP_MEMBERS}}


def request_schema() -> dict:
    schema = SweepRequest.model_json_schema()
    schema["properties"]["label"].pop("default", None)
    schema["properties"]["budget"].pop("default", None)
    schema["example"] = {"noses": ["hemispherical", "blunt"], "velocities": "30:90:20", "preset": "tiny"}
    return schema


_FLAG_FIELDS = {"--velocities": "velocities", "--nose": "noses", "--ensemble": "ensemble", "--link": "link",
                "--tolerance": "tolerance", "--budget": "budget"}


def _rejected(message: str, field: str | None, allowed: Any = None, title: str = "Invalid sweep") -> ProblemError:
    item: dict[str, Any] = {"field": field, "message": message}
    if allowed is not None:
        item["allowed"] = allowed
    return ProblemError(422, "invalid-sweep", title, f"{field}: {message}" if field else message, errors=[item])


def default_budget(settings: Settings, points: int, members: int) -> int:
    """A refinement's budget when the request leaves it out: DEFAULT_BUDGET, or the whole points'
    runs the per-client queue cap leaves after the sweep's first `points` x `members` runs, the
    smaller (at least one point: a sweep the cap cannot refine is then refused naming the cap)."""
    room = settings.max_queued_per_client - points * members
    return max(members, min(DEFAULT_BUDGET, room) // members * members)


def checked_plan(settings: Settings, body: Any) -> Plan:
    """The body as a checked Plan within the service's limits; 422 ProblemError naming the field."""
    if not isinstance(body, dict):
        raise _rejected("expected a JSON object with noses, velocities, preset, ...", None)
    try:
        req = SweepRequest.model_validate(body)
    except ValidationError as e:
        errors = _field_errors(e)
        if any((x["field"] or "").startswith("velocities.") for x in errors):  # the union's two branches: one item
            msg = "speeds are a list of numbers (m/s) or a string A:B:STEP or V1,V2,..."
            errors = [x for x in errors if not (x["field"] or "").startswith("velocities.")]
            errors.append({"field": "velocities", "message": msg})
            raise ProblemError(422, "invalid-sweep", "Invalid sweep",
                               "; ".join(f"{x['field']}: {x['message']}" for x in errors), errors=errors) from None
        for x in errors:  # the whole range, not only the bound that failed
            if x["field"] in RANGES:
                x["allowed"] = RANGES[x["field"]]
        raise ProblemError(422, "invalid-sweep", "Invalid sweep", describe_error(e), errors=errors) from None
    strict = _strict_section_errors(body)
    if strict:
        raise ProblemError(422, "invalid-sweep", "Invalid sweep",
                           "; ".join(f"{e['field']}: {e['message']}" for e in strict), errors=strict)
    for key in ("tolerance", "budget"):
        if key in body and not req.refine_limit:
            raise _rejected("only with refine_limit: true (it sets the refinement)", key)
    for key in ("nose", "impact_velocity"):
        if key in req.projectile:
            raise _rejected(f"the sweep gives the {key} of each point (noses, velocities): leave it out",
                            f"projectile.{key}")
    try:
        speeds = (parse_velocities([req.velocities]) if isinstance(req.velocities, str)
                  else sorted(set(float(v) for v in req.velocities)))
    except SweepError as e:
        raise _rejected(str(e).removeprefix(f"{e.flag}: "), "velocities") from None
    try:
        base = make_preset(req.preset, nose=req.noses[0], plate=req.plate,  # speeds: Plan.check, per point
                           material=req.material, projectile=req.projectile, numerics=req.numerics)
    except ValidationError as e:
        raise ProblemError(422, "invalid-scene", "Invalid scene", describe_error(e), errors=_field_errors(e)) from None
    except ValueError as e:
        raise _rejected(str(e), None, title="Invalid scene") from None
    budget = req.budget if req.budget is not None else default_budget(settings, len(req.noses) * len(speeds),
                                                                      req.ensemble)
    plan = Plan(base=base, noses=list(req.noses), speeds=speeds, members=req.ensemble, link=req.link,
                refine=req.refine_limit, tolerance=req.tolerance, budget=budget)
    try:
        plan.check()
    except SweepError as e:
        field = _FLAG_FIELDS.get(e.flag)
        msg = str(e).removeprefix(f"{e.flag}: ")
        allowed: Any = None
        if field == "velocities" and "allowed range" in msg:
            allowed = {"ge": lowest_impact_velocity(base), "le": plan.limit}
        elif field == "velocities" and "cap of" in msg:
            allowed = {"runs": MAX_SWEEP_MEMBERS}
        elif field == "ensemble":
            allowed = {"ge": 1, "le": MAX_MEMBERS}
        elif field == "tolerance":
            allowed = RANGES["tolerance"]
        elif field == "budget":
            allowed = {"ge": plan.members, "le": MAX_SWEEP_MEMBERS}
        raise _rejected(msg, field, allowed) from None
    try:  # the service's limits, on every point's (first member's) scene; the time step once per nose
        for nose in plan.noses:
            dt = accepted_time_step(plan.member_scenes(nose, plan.speeds[-1])[0])
            for v in plan.speeds:
                sc = plan.member_scenes(nose, v)[0] if plan.members > 1 else plan.scene(nose, v)
                check_impact(sc)
                check_limits(sc, settings.max_points, settings.max_end_time, settings.max_bonds)
                check_run_limits(sc, dt, settings.max_steps, settings.max_snapshot_bytes)
    except SceneRejected as e:
        kind = "scene-too-large" if e.limit else "invalid-scene"
        raise ProblemError(422, kind, e.title, e.detail, errors=e.errors, limit=e.limit) from None
    return plan


def plan_record(plan: Plan) -> dict[str, Any]:
    """What service.jobs.sweeps reads back: the plan, in the record's request."""
    out = {"noses": plan.noses, "speeds": plan.speeds, "members_per_point": plan.members, "link": plan.link,
           "speed_limit": plan.limit}
    if plan.refine:  # only then: a plain sweep's record (and its hash) stays as it was
        out["refine"] = {"tolerance": plan.tolerance, "budget": plan.budget}
    return out


def sweep_hash(plan: Plan) -> str:
    """The sweep's identity (idempotency keys compare it): the base scene and the plan."""
    text = json.dumps({"scene": plan.base.scene_hash(), **plan_record(plan)}, sort_keys=True)
    return "sweep-" + hashlib.sha256(text.encode()).hexdigest()[:32]


def submit_sweep(store: Store, settings: Settings, body: Any, key: str | None,
                 client: str | None = None) -> tuple[dict, bool]:
    """(sweep record, replayed): a new sweep record with one member job per run of the plan
    (nose, speed, member: in that order), each a cache hit where the scene ran before."""
    plan = checked_plan(settings, body)
    h = sweep_hash(plan)
    try:
        prior = replayed(store, key, h)
        if prior is not None:
            return prior, True
        check_space(settings.data, settings.min_free_bytes)
        reserve = plan.budget if plan.refine else 0  # runs the refinement may queue later
        # a refining sweep's rounds so far and its budget left (service.jobs.sweeps)
        refinement = {"refinement": {"budget_left": plan.budget, "rounds": []}} if plan.refine else {}
        members = [new_record(store, settings, sc, None, client=client)
                   for nose in plan.noses for v in plan.speeds for sc in plan.member_scenes(nose, v)]
        record = {"id": new_job_id(), "status": "queued", "kind": KIND, "scene": plan.base.model_dump(mode="json"),
                  "scene_hash": h, "engine_version": engine.__version__, "preset": plan.base.preset,
                  "request": {"plan": plan_record(plan), "body": body, **refinement}, "idempotency_key": key,
                  "client": client, "label": body.get("label"), "members": [m["id"] for m in members]}
        try:
            job, created = store.insert(record, members, admit=(client, settings.max_queued,
                                                                settings.max_queued_per_client, reserve))
        except QueueFull as e:
            for r in [record, *members]:
                remove_job_files(settings.results_dir, r["id"])
            if reserve and e.adding - reserve <= e.limit:  # the budget tipped it over
                raise _queue_full(e, "budget", "a smaller refinement budget") from None
            raise _queue_full(e, "velocities", "fewer noses, speeds or members per point (ensemble)") from None
        except Exception:
            for r in [record, *members]:
                remove_job_files(settings.results_dir, r["id"])
            raise
        if not created:
            for r in [record, *members]:
                remove_job_files(settings.results_dir, r["id"])
            if job["scene_hash"] != h:
                raise _key_reused()
        return job, not created
    except sqlite3.OperationalError as e:
        if is_disk_full(e):
            raise insufficient_storage(f"the job database cannot grow ({e}); new sweeps are refused until "
                                       f"space is freed in the data folder") from None
        raise
