"""GET /scene-fields and GET /presets: what the lab page builds its form from."""
from __future__ import annotations

import pytest

from engine.presets import PRESET_NAMES, preset
from engine.scene import Material, Numerics, Plate, Projectile
from service.intake.scene_fields import unit_of

MODELS = {"plate": Plate, "material": Material, "projectile": Projectile, "numerics": Numerics}


@pytest.mark.parametrize("description, unit", [
    ("sheet thickness, m", "m"), ("impact speed, m/s", "m/s"), ("kg", "kg"), ("E, Pa", "Pa"),
    ("rho, kg/m^3 (paper gives none)", "kg/m^3"), ("K_Ic, Pa m^0.5 (brittle law)", "Pa m^0.5"),
    ("m = delta/dx, - (ignored when horizon is given)", "-"),  # not the "m" it starts with
    ("cap of the simulated time, s: a run goes on", "s"), ("conical nose: included apex angle, deg", "deg"),
    ("explicit time step, s (None = from dt_safety)", "s"), ("number of damage snapshots", None),
    ("offset from the symmetric position, in lattice spacings, each in [0, 0.5]", "dx"),
])
def test_unit_of_a_description(description, unit):
    assert unit_of(description) == unit


def test_every_scene_field_is_listed_once_with_its_range(bare):
    fields = bare.get("/scene-fields").json()["fields"]
    paths = [f["path"] for f in fields]
    expected = [f"{s}.{name}" for s, model in MODELS.items() for name in model.model_fields]
    assert sorted(paths) == sorted(expected) and len(paths) == len(set(paths))
    by = {f["path"]: f for f in fields}
    thickness = {"unit": "m", "exclusiveMinimum": 1e-4, "maximum": 2e-2, "nullable": False}
    assert {k: by["plate.thickness"][k] for k in thickness} == thickness
    assert by["numerics.horizon"]["nullable"] and by["numerics.horizon"]["unit"] == "m"
    assert by["projectile.nose"]["enum"] == ["hemispherical", "conical", "blunt"]
    assert by["numerics.registration"]["type"] == "array" and len(by["numerics.registration"]["items"]) == 2
    assert by["material.poisson_ratio"]["fixed"] == 0.25
    # every real-valued field says its SI unit ("-" when dimensionless)
    missing = [f["path"] for f in fields if f["type"] == "number" and not f["unit"]]
    assert missing == [], missing


def test_presets_are_the_engines(bare):
    body = bare.get("/presets").json()
    assert body["default"] in PRESET_NAMES and set(body["presets"]) == set(PRESET_NAMES)
    for name in PRESET_NAMES:
        assert body["presets"][name] == preset(name).model_dump(mode="json"), name
