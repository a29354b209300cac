"""POST /jobs bodies -> validated engine Scenes, with the service's size limits.

Validation is the engine's own (pydantic models in engine.scene), so the HTTP API and the CLI
accept and refuse exactly the same scenes; the service adds its configurable limits on the
model's points, the simulated time, the steps to the cap and the snapshots' memory, so that every
accepted job ends in bounded time and memory. The time step is checked on a small patch of the lattice
(engine.model.stable_dt_bound, exact and a few milliseconds); nothing here runs a simulation.
"""
from __future__ import annotations

import json
import math
import re
from functools import cache
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator

from engine import PRESET_NAMES
from engine.ensemble import MAX_MEMBERS, member_scenes
from engine.presets import preset as make_preset
from engine.scene import (
    SHARE,
    Material,
    Nose,
    Numerics,
    Plate,
    Projectile,
    Scene,
    describe_error,
    estimated_points,
    resolve_symmetry,
)

DEFAULT_PRESET = "standard"  # same default as `pdimpact simulate`: one request, one answer

MAX_LABEL = 200  # characters
LABEL_PATTERN = r"^[^\x00-\x1f\x7f]*$"  # any text but control characters (one line in a listing)

PresetName = Literal[PRESET_NAMES]  # type: ignore[valid-type]


class JobRequest(BaseModel):
    """Body of POST /jobs. Sections are partial: the fields given override the preset's.

    Strict at the HTTP edge: no coercion (`true` or `"100"` is not a number) and an explicit
    null is refused where it would only mean "not given" (leave the field out instead)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    # None is the "not given" default only; an explicit null is refused by _no_null
    nose: Nose = Field(None, description="projectile nose (overrides projectile.nose)")
    impact_velocity: float = Field(None, description="impact speed, m/s")
    preset: PresetName = Field(DEFAULT_PRESET, description="canonical scene to start from")
    plate: dict[str, Any] = Field(default_factory=dict, description="overrides of plate fields")
    material: dict[str, Any] = Field(default_factory=dict, description="overrides of material fields")
    projectile: dict[str, Any] = Field(default_factory=dict, description="overrides of projectile fields")
    numerics: dict[str, Any] = Field(default_factory=dict, description="overrides of numerics fields")
    ensemble: int = Field(None, ge=2, le=MAX_MEMBERS,
                          description="run this many members with the lattice shifted under the "
                                      "impact axis (full plate, each a job of its own) and report "
                                      "them as one job: mean, spread and uncertainty")
    label: str = Field(None, min_length=1, max_length=MAX_LABEL, pattern=LABEL_PATTERN,
                       description="free text naming the job for people (shown in listings, searched by "
                                   "GET /jobs?q=); not part of the scene, so it never changes the scene_hash")

    @field_validator("*", mode="before")
    @classmethod
    def _no_null(cls, v):
        if v is None:
            raise ValueError("null is not allowed here: leave the field out for its default")
        return v


SECTIONS = {"plate": Plate, "material": Material, "projectile": Projectile, "numerics": Numerics}


@cache
def _strict_type(model: type[BaseModel], name: str) -> TypeAdapter | None:
    field = model.model_fields.get(name)
    return None if field is None else TypeAdapter(field.annotation)


def _strict_section_errors(body: dict) -> list:
    """Type errors of the section fields without the engine's coercion (the engine reads CLI
    strings too, so it converts "100" and true; a JSON client must send the number). Only the
    type is checked here, as JSON; ranges and unknown fields are the engine's."""
    out = []
    for section, model in SECTIONS.items():
        values = body.get(section)
        if not isinstance(values, dict):
            continue
        for name, value in values.items():
            adapter = _strict_type(model, name)
            if adapter is None:
                continue
            try:
                adapter.validate_json(json.dumps(value), strict=True)
            except ValidationError as e:
                msg = e.errors()[0].get("msg", "invalid value")
                if value is None:
                    msg = "null is not allowed here: give a value, or leave the field out to keep the preset's"
                out.append({"field": f"{section}.{name}", "message": msg})
    return out


class SceneRejected(ValueError):
    """The body does not describe a runnable scene. `errors` lists {field, message} items."""

    def __init__(self, detail: str, errors: list, title: str = "Invalid scene", limit: dict | None = None):
        super().__init__(detail)
        self.detail, self.errors, self.title, self.limit = detail, errors, title, limit


_FIELD_IN_MESSAGE = re.compile(r"^((?:plate|material|projectile|numerics)\.[a-z_]+)\b")


def _field_errors(err: ValidationError, prefix: tuple = ()) -> list:
    out = []
    for e in err.errors():
        loc = ".".join(str(x) for x in prefix + tuple(e.get("loc", ())))
        # model-level checks sit on the section (or the scene) and name the field in their message
        m = _FIELD_IN_MESSAGE.match(e.get("msg", "").removeprefix("Value error, "))
        if m and m.group(1).startswith(loc):
            loc = m.group(1)
        ctx = {k: v for k, v in (e.get("ctx") or {}).items() if k in ("gt", "ge", "lt", "le", "expected")}
        item = {"field": loc or None, "message": e.get("msg", "").removeprefix("Value error, ")}
        if ctx:
            item["allowed"] = {k: (v if isinstance(v, (int, float, str)) else str(v)) for k, v in ctx.items()}
        out.append(item)
    return out


def request_schema() -> dict:
    """JSON schema of the body for /openapi.json: the engine's section models, every field optional."""
    schema = JobRequest.model_json_schema()
    props = schema["properties"]
    for name in ("nose", "impact_velocity", "ensemble", "label"):  # "not given" is leaving them out, not null
        props[name].pop("default", None)
    for name, model in (("plate", Plate), ("material", Material), ("projectile", Projectile),
                        ("numerics", Numerics)):
        sub = model.model_json_schema()
        sub.pop("required", None)
        sub["description"] = f"{name} fields overriding the preset (all optional)"
        props[name] = sub
    schema["example"] = {"nose": "conical", "impact_velocity": 150, "preset": "tiny"}
    return schema


def build_scene(body: Any) -> tuple[Scene, list]:
    """Validate a decoded JSON body and resolve it to a full Scene and, for an ensemble, the
    members' scenes (else []); raises SceneRejected."""
    if not isinstance(body, dict):
        raise SceneRejected("the body must be a JSON object with nose, impact_velocity, preset, ...",
                            [{"field": None, "message": "expected a JSON object"}])
    try:
        req = JobRequest.model_validate(body)
    except ValidationError as e:
        raise SceneRejected(describe_error(e), _field_errors(e)) from None
    strict = _strict_section_errors(body)
    if strict:
        raise SceneRejected("; ".join(f"{e['field']}: {e['message']}" for e in strict), strict)
    proj = dict(req.projectile)
    for key in ("nose", "impact_velocity"):
        top = getattr(req, key)
        if top is not None and key in proj and proj[key] != top:
            msg = f"{key} is given twice with different values ({top!r} and projectile.{key} = {proj[key]!r})"
            raise SceneRejected(msg, [{"field": key, "message": msg}])
    try:
        scene = make_preset(req.preset, nose=req.nose, impact_velocity=req.impact_velocity, plate=req.plate,
                            material=req.material, projectile=proj, numerics=req.numerics)
        return scene, (member_scenes(scene, req.ensemble) if req.ensemble else [])
    except ValidationError as e:
        raise SceneRejected(describe_error(e), _field_errors(e)) from None
    except ValueError as e:  # the engine's own one-line messages (unknown section, ...)
        field = "ensemble" if str(e).startswith("ensemble") else None
        raise SceneRejected(str(e), [{"field": field, "message": str(e)}]) from None


def model_points(scene: Scene) -> int:
    """Points of the model that will run: its share of the plate (a quarter, a half or all of it)."""
    return int(estimated_points(scene) * SHARE[resolve_symmetry(scene)])


# bytes a snapshot holds per material point: position and displacement (3 float64 each), damage (float64)
SNAPSHOT_POINT_BYTES = 7 * 8

_FIELD_AT_START = re.compile(r"^((?:numerics|projectile)\.[a-z_]+)\b")


def check_time_step(scene: Scene) -> float:
    """The time step the scene will run with, s. Refuses a numerics.dt outside [0.05, 1] x the
    stable bound (or a step the projectile would jump) before the job is queued, with the engine's
    own message; the allowed range is in the error item."""
    from engine import SceneError
    from engine.model import check_time_step as engine_check
    from engine.model import dt_range, stable_dt_bound

    bound = stable_dt_bound(scene)
    try:
        return engine_check(scene, bound)
    except SceneError as e:
        m = _FIELD_AT_START.match(str(e))
        field = m.group(1) if m else None
        item = {"field": field, "message": str(e)}
        if field == "numerics.dt":
            lo, hi = dt_range(bound)
            item["allowed"] = {"ge": lo, "le": hi}
        elif field == "numerics.dt_safety":
            item["allowed"] = {"ge": dt_range(1.0)[0], "le": 1.0}
        raise SceneRejected(str(e), [item]) from None


def _too_large(msg: str, field: str, allowed: dict, limit: dict) -> SceneRejected:
    return SceneRejected(msg, [{"field": field, "message": msg, "allowed": allowed}],
                         title="Scene too large", limit=limit)


def check_limits(scene: Scene, max_points: int, max_end_time: float) -> None:
    """Refuse scenes over the service's configured size; the message names the limit."""
    n = model_points(scene)
    if n > max_points:
        msg = (f"numerics.dx ({scene.numerics.dx} m) gives a model of about {n:,} points, over this "
               f"service's limit of {max_points:,}: use a larger numerics.dx or a smaller plate.span_diameter")
        raise _too_large(msg, "numerics.dx", {"max_points": max_points}, {"max_points": max_points, "points": n})
    t = scene.cap_time
    if t > max_end_time:
        name = "numerics.end_time" if scene.numerics.end_time is not None else "numerics.max_time"
        msg = f"{name} ({t} s) is over this service's limit of {max_end_time} s"
        raise _too_large(msg, name, {"le": max_end_time}, {"max_end_time": max_end_time})


def run_steps(scene: Scene, dt: float) -> int:
    """Time steps to the cap: the most a run of the scene takes."""
    return math.ceil(scene.cap_time / dt)


def snapshot_bytes(scene: Scene) -> int:
    """Memory the damage snapshots of a run hold, bytes: numerics.snapshots and the final one, each
    with every material point of the model."""
    return (scene.numerics.snapshots + 1) * model_points(scene) * SNAPSHOT_POINT_BYTES


def check_run_limits(scene: Scene, dt: float, max_steps: int, max_snapshot_bytes: int) -> None:
    """Refuse runs over the service's step count or snapshot memory (dt: the time step the scene
    runs with, check_time_step); together with check_limits every accepted job ends in bounded
    time and memory."""
    steps = run_steps(scene, dt)
    if steps > max_steps:
        cap = "numerics.end_time" if scene.numerics.end_time is not None else "numerics.max_time"
        field = "numerics.dt" if scene.numerics.dt is not None else "numerics.dt_safety"
        msg = (f"{cap} ({scene.cap_time} s) at a time step of {dt:.4g} s is {steps:,} steps, over this service's "
               f"limit of {max_steps:,}: use a larger {field}, a shorter {cap} or a larger numerics.dx")
        raise _too_large(msg, field, {"max_steps": max_steps}, {"max_steps": max_steps, "steps": steps})
    b = snapshot_bytes(scene)
    if b > max_snapshot_bytes:
        n = model_points(scene)
        most = max(0, max_snapshot_bytes // (n * SNAPSHOT_POINT_BYTES) - 1)
        msg = (f"numerics.snapshots ({scene.numerics.snapshots}, and a final one) of about {n:,} points hold "
               f"{b / 2**20:,.0f} MiB, over this service's limit of {max_snapshot_bytes / 2**20:,.0f} MiB: use at "
               f"most {most} snapshots, a larger numerics.dx or a smaller plate.span_diameter")
        raise _too_large(msg, "numerics.snapshots", {"le": most},
                         {"max_snapshot_bytes": max_snapshot_bytes, "snapshot_bytes": b})


# bytes the result file takes per point and snapshot before compression, as engine.io.hdf5.raw_bytes
# counts them (position, displacement, velocity: 3 float64 each; damage: float64)
RESULT_POINT_BYTES = 3 * 8 * 3 + 8


def result_bytes(scene: Scene) -> int:
    """The most the job's HDF5 file needs while it is written, bytes, from the scene alone: the
    bound engine.io.hdf5.write_result checks before it writes (snapshots of the model and, mirrored
    from a quarter or half model, of the whole plate; the points' static arrays; 1 MiB of headers),
    plus the history columns. Workers claim a job only when this fits the data folder."""
    n, plate_n = model_points(scene), estimated_points(scene)
    copies = 0 if resolve_symmetry(scene) == "full" else 1  # a full model's plate is links
    k = scene.numerics.snapshots + 1
    history = (scene.numerics.history_points + 1) * 16 * 8
    return (n + copies * plate_n) * RESULT_POINT_BYTES * k + (plate_n + n) * 48 + history + 2**20


def check_impact(scene: Scene) -> None:
    """Refuse an impact too slow to matter: a nose that cannot advance one lattice spacing before
    the cap does nothing the lattice resolves (and speeds near float64's smallest, 1e-320 m/s,
    would only end in the engine's energy guard, whose advice is about the time step)."""
    v, dx, cap = scene.projectile.impact_velocity, scene.numerics.dx, scene.cap_time
    lowest = dx / cap
    if v < lowest:
        cap_name = "numerics.end_time" if scene.numerics.end_time is not None else "numerics.max_time"
        msg = (f"impact_velocity ({v:.4g} m/s) moves the nose less than one lattice spacing (numerics.dx = "
               f"{dx:g} m) before the cap ({cap_name} = {cap:g} s): nothing the model resolves would happen; "
               f"use at least {lowest:.4g} m/s (up to 1500), a longer {cap_name} or a smaller numerics.dx")
        raise SceneRejected(msg, [{"field": "impact_velocity", "message": msg,
                                   "allowed": {"ge": lowest, "le": 1500.0}}])
