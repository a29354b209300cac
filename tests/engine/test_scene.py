"""Input validation: out-of-range or inconsistent scenes are refused with the field named."""
import pytest
from pydantic import ValidationError

from engine import SceneError, preset
from engine.model import build_model
from engine.scene import Scene, describe_error, parse_assignments


@pytest.mark.parametrize("section,field,value,needle", [
    ("projectile", "impact_velocity", -5, "projectile.impact_velocity"),
    ("projectile", "impact_velocity", 1e5, "projectile.impact_velocity"),
    ("projectile", "nose", "ogive", "projectile.nose"),
    ("projectile", "edge_radius", 0.01, "projectile.edge_radius"),
    ("plate", "thickness", -1, "plate.thickness"),
    ("material", "poisson_ratio", 0.3, "poisson_ratio"),
    ("material", "ultimate_stretch", 0.001, "ultimate_stretch"),
    ("numerics", "dx", 0.0003, "numerics.dx"),
    ("numerics", "dx", 1e-5, "numerics.dx"),
    ("numerics", "dt_safety", 1.5, "numerics.dt_safety"),
    ("numerics", "symmetry", "eighth", "numerics.symmetry"),
    ("numerics", "colour", 1, "numerics.colour"),
])
def test_bad_fields_are_named(section, field, value, needle):
    with pytest.raises((ValidationError, ValueError)) as e:
        preset("tiny", **{section: {field: value}})
    assert needle in describe_error(e.value)


def test_range_is_given():
    with pytest.raises(ValidationError) as e:
        preset("tiny", numerics={"dt_safety": 2})
    assert "le 1" in describe_error(e.value)


def test_projectile_wider_than_span_is_refused():
    with pytest.raises(ValidationError) as e:
        preset("tiny", projectile={"diameter": 0.03})
    assert "projectile.diameter" in describe_error(e.value)


def test_too_many_points_is_refused():
    with pytest.raises(ValidationError) as e:
        preset("standard", numerics={"dx": 5e-5, "horizon": None})
    assert "over the limit" in describe_error(e.value)


def test_a_horizon_out_of_range_in_lattice_spacings_is_refused():
    # the standard preset holds delta = 0.754 mm: dx = 0.05 mm would make it 15 spacings
    with pytest.raises(ValidationError) as e:
        preset("standard", numerics={"dx": 5e-5})
    msg = describe_error(e.value)
    assert "numerics.horizon" in msg and "1.5 to 8" in msg


def test_presets_refine_under_a_fixed_horizon():
    std = preset("standard")
    finer = preset("standard", numerics={"dx": 0.2e-3})
    assert finer.horizon == std.horizon and finer.horizon_factor_used == pytest.approx(3.77, abs=0.01)
    assert preset("fine").horizon == std.horizon and preset("fine").layers == 5


def test_dt_above_stable_bound_is_refused():
    with pytest.raises(SceneError, match="numerics.dt"):
        build_model(preset("tiny", numerics={"dt": 1e-6}))
    ok = build_model(preset("tiny"))
    assert build_model(preset("tiny", numerics={"dt": 0.5 * ok.dt_stable})).dt == 0.5 * ok.dt_stable


def test_unknown_preset_and_section():
    with pytest.raises(ValueError, match="preset 'huge'"):
        preset("huge")
    with pytest.raises(ValueError, match="section 'plates'"):
        preset("tiny", plates={"thickness": 1e-3})


def test_assignments_parse_json_values():
    assert parse_assignments(["numerics.dx=0.0005", "material.bond_law=brittle", "numerics.threads=null"]) == {
        "numerics": {"dx": 0.0005, "threads": None}, "material": {"bond_law": "brittle"}}
    with pytest.raises(ValueError, match="SECTION.FIELD=VALUE"):
        parse_assignments(["dx=1"])


def test_scene_hash_is_canonical():
    a = preset("tiny", nose="conical", impact_velocity=150)
    b = Scene.model_validate(a.model_dump(mode="json"))
    assert a.scene_hash() == b.scene_hash()
    assert a.scene_hash() != preset("tiny", nose="conical", impact_velocity=151).scene_hash()
    assert a.model_copy(update={"preset": None}).scene_hash() == a.scene_hash()  # label not hashed


@pytest.mark.parametrize("name,sections", [
    ("tiny", {}), ("coarse", {}), ("tiny", {"plate": {"span_shape": "square"}}),
    ("tiny", {"numerics": {"dx": 1e-3 / 3}}), ("tiny", {"numerics": {"surface_correction": False}}),
    ("tiny", {"numerics": {"symmetry": "full"}}),
])
def test_patch_bound_equals_the_plate_bound(name, sections):
    from engine.model import stable_dt_bound

    scene = preset(name, **sections)
    # every free point sees bulk or clamp (bulk-corrected) neighbours, so a small patch gives the
    # same minimum as the whole sheet
    assert stable_dt_bound(scene) == pytest.approx(build_model(scene).dt_stable, rel=1e-12)
