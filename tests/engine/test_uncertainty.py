"""The uncertainty a result states: from the calibration file, per discretisation, honest where there is none."""
from types import SimpleNamespace

import pytest

from engine import preset
from engine.uncertainty import CALIBRATIONS, calibration, calibration_key, uncertainty


def result(scene, drop: float, outcome: str = "perforated", decided: bool = True):
    return SimpleNamespace(scene=scene, velocity_drop=drop, outcome=outcome, decided=decided,
                           perforated=outcome == "perforated")


@pytest.mark.parametrize("name", ["coarse", "standard", "fine"])
def test_every_preset_on_the_paper_plate_is_calibrated(name):
    scene = preset(name, nose="conical", impact_velocity=150.0)
    cal = calibration(scene)
    assert cal is not None, f"{name}: no calibration in engine/calibration.json for {calibration_key(scene)}"
    u, method = uncertainty(result(scene, 12.0))
    assert u == pytest.approx(cal.of(12.0)) and u > 0.0
    assert method.startswith("calibrated") and "extrapolated" not in method


def test_the_reference_is_tighter_than_standard_and_standard_than_coarse():
    u = {n: calibration(preset(n)).of(13.0) for n in ("coarse", "standard", "fine")}
    assert u["fine"] < u["standard"] < u["coarse"]


def test_a_scene_unlike_the_calibration_runs_says_extrapolated():
    scene = preset("standard", nose="conical", impact_velocity=80.0, projectile={"cone_angle_deg": 20.0})
    u, method = uncertainty(result(scene, 17.0))
    assert u is not None and "extrapolated" in method


def test_no_calibration_no_number():
    scene = preset("standard", numerics={"dx": 1e-3 / 3})  # 3 layers: not a calibrated lattice
    assert calibration_key(scene) not in CALIBRATIONS
    u, method = uncertainty(result(scene, 12.0))
    assert u is None and "not calibrated" in method


def test_undecided_and_stopped_runs():
    scene = preset("standard")
    u, method = uncertainty(result(scene, 20.0, "undecided", decided=False))
    assert u is None and "undecided" in method
    u, method = uncertainty(result(scene, 100.0, "rebounded"))
    assert u == 0.0 and "not perforated" in method


def test_near_the_ballistic_limit_the_calibration_is_called_extrapolated():
    # 42 m/s on coarse lost 30 m/s (72 %); the calibration runs lost 4-15 %
    scene = preset("coarse", nose="hemispherical", impact_velocity=42.0)
    u_far, far = uncertainty(result(scene, 0.1 * 42.0))
    u_near, near = uncertainty(result(scene, 30.0))
    assert "ballistic limit" not in far and "ballistic limit" in near and "extrapolated" in near
    assert u_near is not None and u_near >= u_far  # still the calibrated floor, never hidden


def test_a_calibration_covers_every_registration_of_its_lattice():
    # the key holds no registration: the standard lattice's u is the same wherever it sits under the axis
    cals = {calibration(preset("standard", numerics={"registration": reg}))
            for reg in ((0.0, 0.0), (0.3535533905932738, 0.0), (0.2, 0.4))}
    assert len(cals) == 1 and None not in cals
    # and it covers the worst of the registrations measured: the reference within 2u of every case
    import json

    from engine.uncertainty import CALIBRATION_FILE

    entry = next(c for c in json.loads(CALIBRATION_FILE.read_text())["calibrations"]
                 if c["layers"] == 4 and c["family"] == "centre" and c["precision"] == "mixed")
    assert len(entry["registrations"]) >= 2 and 2 * entry["u_abs"] >= entry["max_error"]


def test_the_key_carries_dx_and_the_horizon():
    # a 2 mm plate on the coarse lattice has 4 layers at m = 3.015, like standard, but its dx (0.5 mm)
    # and horizon (1.5 mm) are not standard's: no calibration, no number
    scene = preset("coarse", plate={"thickness": 0.002})
    assert scene.layers == 4 and calibration(scene) is None
    u, method = uncertainty(result(scene, 12.0))
    assert u is None and "not calibrated" in method
    from engine.uncertainty import domain_warning

    assert "no calibration for this lattice" in domain_warning(result(scene, 12.0))  # loud, not only a null


def test_a_bond_law_or_precision_without_a_measured_calibration_has_none():
    assert calibration(preset("standard", material={"bond_law": "brittle"})) is None
    assert calibration(preset("standard", numerics={"precision": "float32"})) is None
    # float64 was measured equal to mixed (docs/accuracy.md, precision): it shares the calibration, and says so
    f64, mixed = calibration(preset("standard", numerics={"precision": "float64"})), calibration(preset("standard"))
    assert f64.u_abs == mixed.u_abs and "float64 shares the mixed calibration" in f64.equivalent
    u, method = uncertainty(result(preset("standard", nose="conical", impact_velocity=150.0,
                                          numerics={"precision": "float64"}), 12.0))
    assert u == pytest.approx(mixed.u_abs) and "float64 shares" in method


@pytest.mark.parametrize("overrides, words", [
    ({"impact_velocity": 70.0}, "impact speed of 70 m/s, outside the calibration runs' 100-180 m/s"),
    ({"projectile": {"axis_x": 0.002}}, "off-centre impact (projectile.axis_x/axis_y)"),
    ({"projectile": {"obliquity_deg": 20.0}}, "an oblique impact (projectile.obliquity_deg = 20 deg"),
    ({"plate": {"span_diameter": 0.03}}, "plate.span_diameter"),
    ({"projectile": {"mass": 0.01}}, "projectile.mass"),
    ({"projectile": {"cone_angle_deg": 45.0}}, "projectile.cone_angle_deg"),
    ({"material": {"density": 7000.0}}, "material.density"),
])
def test_outside_the_domain_the_number_stays_with_a_warning_naming_what_differs(overrides, words):
    from engine.uncertainty import domain_differences, domain_warning

    kw = {"nose": "conical", "impact_velocity": overrides.pop("impact_velocity", 150.0)}
    scene = preset("standard", **kw, **overrides)
    drop = 0.08 * kw["impact_velocity"]  # inside the calibrated drop fractions
    assert any(words in d for d in domain_differences(scene, drop, calibration(scene))), \
        domain_differences(scene, drop, calibration(scene))
    res = result(scene, drop)
    w = domain_warning(res)
    assert w is not None and words in w and w.startswith("outside the calibration's domain")
    u, method = uncertainty(res)
    assert u is not None and "extrapolated" in method


def test_a_drop_outside_the_calibrated_fractions_is_named():
    from engine.uncertainty import domain_differences

    scene = preset("coarse", nose="hemispherical", impact_velocity=100.0)
    cal = calibration(scene)
    assert domain_differences(scene, 10.0, cal) == []  # the paper's case: inside
    diff = domain_differences(scene, 16.0, cal)
    assert len(diff) == 1 and "drop of 16.0% of the impact speed, outside" in diff[0]


def test_a_calibration_from_older_runs_says_so(monkeypatch):
    from engine import uncertainty as U

    scene = preset("standard", nose="conical", impact_velocity=150.0)
    cal = U.calibration(scene)
    monkeypatch.setitem(U.CALIBRATIONS, U.calibration_key(scene), U.Calibration(
        cal.u_abs, 0.0, "test", engine_version="0.0.1"))
    _, method = uncertainty(result(scene, 12.0))
    assert f"built from engine 0.0.1 runs (this is {U.__version__})" in method


def test_a_material_field_the_bond_law_never_reads_is_no_domain_difference():
    # fracture_toughness sets only brittle bonds: on the ductile law it changes nothing, and once
    # read "outside the calibration's domain: another material.fracture_toughness"
    from engine.uncertainty import differing_fields

    assert differing_fields(preset("coarse", material={"fracture_toughness": 1e8})) == []
    assert differing_fields(preset("coarse", material={"yield_stretch": 0.005})) == ["material.yield_stretch"]
    brittle = differing_fields(preset("coarse", material={"bond_law": "brittle", "ultimate_stretch": 0.05}))
    assert brittle == ["material.bond_law"]  # s_u is unread by brittle bonds; the law itself differs


def test_a_cone_angle_the_lattice_or_the_ladder_does_not_resolve_is_warned():
    # coarse's horizon (1.5 mm) reverses the 45/90 degree order the converged ladder and standard keep;
    # below 45 degrees no lattice was measured
    from engine.uncertainty import nose_angle_warnings

    assert nose_angle_warnings(preset("coarse", nose="conical")) == []  # the paper's 90 degree cone
    assert nose_angle_warnings(preset("coarse", nose="hemispherical")) == []
    (w,) = nose_angle_warnings(preset("coarse", nose="conical", projectile={"cone_angle_deg": 45.0}))
    assert "does not resolve the nose angle" in w and "standard preset or finer" in w
    assert nose_angle_warnings(preset("standard", nose="conical", projectile={"cone_angle_deg": 45.0})) == []
    (w,) = nose_angle_warnings(preset("standard", nose="conical", projectile={"cone_angle_deg": 30.0}))
    assert w.startswith("a 30 degree cone is sharper than any validated")
    assert len(nose_angle_warnings(preset("tiny", nose="conical", projectile={"cone_angle_deg": 20.0}))) == 2
