"""POST /jobs bodies -> validated engine Scenes (and an ensemble's member scenes).

Validation is the engine's own (pydantic models in engine.scene), so the HTTP API and the CLI
accept and refuse exactly the same scenes; the body adds strictness at the HTTP edge (no coercion,
no explicit nulls). The service's size limits on the scene are service.intake.limits.
"""
from __future__ import annotations

import json
import re
from functools import cache
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator

from engine import PRESET_NAMES
from engine.ensemble import MAX_MEMBERS, member_scenes
from engine.presets import preset as make_preset
from engine.scene import (
    Material,
    Nose,
    Numerics,
    Plate,
    Projectile,
    Scene,
    describe_error,
)

DEFAULT_PRESET = "standard"  # same default as `pdimpact simulate`: one request, one answer

MAX_LABEL = 200  # characters
LABEL_PATTERN = r"^[^\x00-\x1f\x7f-\x9f\u2028\u2029]*$"  # no control characters nor line breaks (one line in a listing)

PresetName = Literal[PRESET_NAMES]  # type: ignore[valid-type]


class StrictBody(BaseModel):
    """A request body as the HTTP edge takes it: unknown keys and type coercion refused, and no
    field given as null (leave a field out for its default)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    @field_validator("*", mode="before")
    @classmethod
    def _no_null(cls, v):
        if v is None:
            raise ValueError("null is not allowed here: leave the field out for its default")
        return v


class JobRequest(StrictBody):
    """Body of POST /jobs. Sections are partial: the fields given override the preset's.

    Strict at the HTTP edge: no coercion (`true` or `"100"` is not a number) and an explicit
    null is refused where it would only mean "not given" (leave the field out instead)."""


    # None is the "not given" default only; an explicit null is refused by _no_null
    # (the annotations are what a client may send, as the schema shows them: hence the ignores)
    nose: Nose = Field(None, description="projectile nose (overrides projectile.nose)")  # type: ignore[arg-type]
    impact_velocity: float = Field(None, description="impact speed, m/s")  # type: ignore[assignment]
    preset: PresetName = Field(DEFAULT_PRESET, description="canonical scene to start from")
    plate: dict[str, Any] = Field(default_factory=dict, description="overrides of plate fields")
    material: dict[str, Any] = Field(default_factory=dict, description="overrides of material fields")
    projectile: dict[str, Any] = Field(default_factory=dict, description="overrides of projectile fields")
    numerics: dict[str, Any] = Field(default_factory=dict, description="overrides of numerics fields")
    ensemble: int = Field(None, ge=2, le=MAX_MEMBERS,  # type: ignore[assignment]
                          description="run this many members with the lattice shifted under the "
                                      "impact axis (full plate, each a job of its own) and report "
                                      "them as one job: mean, spread and uncertainty")
    label: str = Field(None, min_length=1, max_length=MAX_LABEL, pattern=LABEL_PATTERN,  # type: ignore[assignment]
                       description="free text naming the job for people (shown in listings, searched by "
                                   "GET /jobs?q=); not part of the scene, so it never changes the scene_hash")


SECTIONS = {"plate": Plate, "material": Material, "projectile": Projectile, "numerics": Numerics}


@cache
def _strict_type(model: type[BaseModel], name: str) -> TypeAdapter | None:
    field = model.model_fields.get(name)
    return None if field is None or field.annotation is None else TypeAdapter(field.annotation)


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
        item: dict[str, Any] = {"field": loc or None, "message": e.get("msg", "").removeprefix("Value error, ")}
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
