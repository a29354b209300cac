"""The scene's fields for a form: one entry per section field, read from the engine's JSON schema
(type, range, unit, whether null is a value), and every preset's values as the defaults.

The unit is the one the field's description names after a comma ("sheet thickness, m"), so the
engine's models stay the one place that says it."""
from __future__ import annotations

import re
from functools import cache

from engine.ensemble import MAX_MEMBERS
from engine.presets import PRESET_NAMES
from engine.presets import preset as make_preset
from engine.scene import Material, Numerics, Plate, Projectile

SECTIONS = (("plate", Plate), ("projectile", Projectile), ("material", Material), ("numerics", Numerics))
_UNITS = r"m/s|kg/m\^3|Pa m\^0\.5|Pa|kg|deg|m|s|-"
_UNIT_AFTER_COMMA = re.compile(rf", ({_UNITS})(?=$|[ :(;])")
_RANGE_KEYS = ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum")
# fields with one allowed value (the engine's model check refuses any other): shown, not edited
FIXED = {"material.poisson_ratio": ("-", 0.25)}  # 3-D bond-based PD fixes it at 1/4


def unit_of(description: str) -> str | None:
    """SI unit named by a field description ("-" dimensionless), or None (a count, a choice)."""
    if re.fullmatch(_UNITS, description):
        return description
    m = _UNIT_AFTER_COMMA.search(description)
    if m:
        return m.group(1)
    return "dx" if "in lattice spacings" in description else None


def _field(section: str, name: str, prop: dict) -> dict:
    options = prop.get("anyOf", [prop])
    value = next((o for o in options if o.get("type") != "null"), prop)
    description = prop.get("description", "")
    out = {"path": f"{section}.{name}", "section": section, "name": name, "title": prop.get("title", name),
           "type": value.get("type", "string"), "nullable": any(o.get("type") == "null" for o in options),
           "unit": unit_of(description), "description": description}
    out.update({k: value[k] for k in _RANGE_KEYS if k in value})
    if out["path"] in FIXED:
        out["unit"], out["fixed"] = FIXED[out["path"]]
    if "enum" in value:
        out["enum"] = value["enum"]
    if value.get("type") == "array":  # a fixed-length tuple (numerics.registration)
        out["items"] = [{k: v for k, v in item.items() if k in ("type", *_RANGE_KEYS)}
                        for item in value.get("prefixItems", [])]
    return out


@cache
def scene_fields() -> dict:
    fields = [_field(section, name, prop) for section, model in SECTIONS
              for name, prop in model.model_json_schema()["properties"].items()]
    return {"fields": fields, "ensemble": {"minimum": 2, "maximum": MAX_MEMBERS}}


@cache
def preset_scenes() -> dict:
    """Each preset's full scene (the values a form starts from), as JSON."""
    return {name: make_preset(name).model_dump(mode="json") for name in PRESET_NAMES}
