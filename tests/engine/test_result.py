"""The Result (engine/result.py) and its summary, the CLI/HTTP contract of docs/results.md: keys,
units, JSON round trip, and what `decided`, `residual_velocity` and `velocity_drop` mean.

One tiny run (the session's shared `tiny_hemi_150`); other outcomes are that result with fields
replaced, which is all `summary()` reads."""
import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from engine import History, Result
from engine.discretization.lattice import CLAMP
from engine.model import build_model
from engine.physics.constants import bulk_modulus, ductile_fracture_energy
from engine.result import HISTORY_FIELDS, discretisation

# the outcomes of docs/results.md (the stop rule lives in the solver, which is being restructured)
OUTCOMES = ("perforated", "embedded", "rebounded", "undecided")
RESULTS_MD = Path(__file__).resolve().parents[2] / "docs" / "results.md"
# docs/results.md, `discretisation` row; ultimate_stretch and fracture_energy for ductile bonds only
DOCUMENTED_DISCRETISATION = {"dx", "layers", "horizon", "horizon_factor", "family", "precision", "symmetry",
                             "bond_law", "ultimate_stretch", "fracture_energy"}


def documented_summary_keys() -> set:
    """The keys of the 'Summary keys' table of docs/results.md (first column, in backticks)."""
    text = RESULTS_MD.read_text()
    table = text.split("## Summary keys", 1)[1].split("\n## ", 1)[0]
    keys = set()
    for line in table.splitlines():
        if line.startswith("| `"):
            keys.update(re.findall(r"`([a-z_]+)`", line.split("|")[1]))
    return keys


@pytest.fixture(scope="module")
def r(tiny_hemi_150):
    return tiny_hemi_150


@pytest.fixture(scope="module")
def summary(r):
    return r.summary()


def test_summary_has_exactly_the_documented_keys(summary):
    documented = documented_summary_keys()
    assert len(documented) > 20  # the table was found and read
    # `ensemble` is added only by an ensemble's aggregate (engine.ensemble)
    assert set(summary) == documented - {"ensemble"}
    assert DOCUMENTED_DISCRETISATION <= set(summary["discretisation"])


def test_summary_is_strict_json_and_round_trips(summary):
    text = json.dumps(summary, allow_nan=False)  # no NaN or infinity: strict JSON for outside tools
    assert json.loads(text) == summary


def test_summary_units_and_consistency(r, summary):
    scene = r.scene
    assert summary["nose"] == "hemispherical" and summary["impact_velocity"] == 150.0
    assert summary["preset"] == "tiny" and summary["scene_hash"] == scene.scene_hash()
    assert summary["dt"] == r.dt and 0 < r.dt <= 0.8 * r.dt_stable * (1 + 1e-12)  # s
    # simulated time is whole steps of dt (s); rounding of the product only
    assert summary["simulated_time"] == pytest.approx(r.n_steps * r.dt, rel=1e-12)
    assert summary["bond_updates_per_s"] == pytest.approx(r.n_bonds * r.n_steps / r.wall_time_s, rel=1e-12)
    d = summary["discretisation"]
    assert d["dx"] == summary["dx"] == scene.effective_dx == 0.5e-3  # m
    assert d["layers"] == 2 and d["symmetry"] == r.symmetry == "quarter" and d["bond_law"] == "ductile"
    assert d["horizon"] == pytest.approx(d["horizon_factor"] * d["dx"], rel=1e-12)  # m
    # G = (18 K delta / 5) s_y (s_u - s_y / 2), J/m^2: 1.5075 mm x 0.006 x 0.027 x 18 x 133 GPa / 5
    K = scene.material.youngs_modulus / 1.5
    assert d["ultimate_stretch"] == 0.03
    assert d["fracture_energy"] == pytest.approx(18 * K * d["horizon"] / 5 * 0.006 * (0.03 - 0.003), rel=1e-12)
    assert 0.0 <= summary["max_damage"] <= 1.0 and 0.0 <= summary["energy_balance_error"] <= summary[
        "energy_balance_error_max"]


def test_counts_are_those_of_the_model_that_ran(r, summary):
    model = build_model(r.scene)
    assert summary["n_points"] == len(model.points.material) == r.reference.shape[0]
    assert summary["n_bonds"] == model.n_bonds
    # the clamp mask marks the clamp ring of the model that ran
    assert r.fixed.sum() == np.count_nonzero(model.points.kind == CLAMP)


def test_residual_velocity_and_velocity_drop_agree(r, summary):
    assert r.outcome == "perforated" and r.perforated and summary["perforated"]
    assert summary["velocity_drop"] == r.velocity_drop == 150.0 - r.residual_velocity
    assert 0.0 < r.residual_velocity < 150.0
    # perforated: the final speed along the flight direction, the history's last row
    assert r.residual_velocity == r.history["velocity"][-1]


def test_a_decided_run_stops_when_it_is_decided(r, summary):
    assert summary["decided"] and summary["outcome"] in OUTCOMES and summary["outcome"] != "undecided"
    assert summary["decided_time"] is not None and summary["decided_time"] == pytest.approx(r.simulated_time)
    assert summary["first_contact_time"] <= summary["last_contact_time"] < summary["decided_time"]
    # tiny's 20 mm span is not the calibration runs' 40 mm: the one warning, naming it
    assert len(summary["warnings"]) == 1 and "plate.span_diameter" in summary["warnings"][0], summary["warnings"]


def test_an_undecided_run_says_so_everywhere(r):
    undecided = dataclasses.replace(r, outcome="undecided", decided=False, decided_time=None,
                                    residual_velocity=140.0)
    s = undecided.summary()
    assert not s["decided"] and s["decided_time"] is None and not s["perforated"]
    assert s["residual_velocity_uncertainty"] is None and "undecided" in s["uncertainty_method"]
    assert any("undecided at the cap" in w for w in s["warnings"])
    # the speed at the cap is an upper bound of v_r; the drop is still v0 - v_r (a lower bound)
    assert s["velocity_drop"] == 150.0 - 140.0


@pytest.mark.parametrize("outcome", ["embedded", "rebounded"])
def test_a_stopped_projectile_has_zero_residual_velocity(r, outcome):
    stopped = dataclasses.replace(r, outcome=outcome, residual_velocity=0.0)
    s = stopped.summary()
    assert not s["perforated"] and s["decided"]
    assert s["velocity_drop"] == s["impact_velocity"] == 150.0
    # not perforated: v_r = 0 by definition, nothing to be uncertain about
    assert s["residual_velocity_uncertainty"] == 0.0 and "not perforated" in s["uncertainty_method"]


def test_a_run_without_contact_is_flagged(r):
    untouched = dataclasses.replace(r, first_contact_time=None, last_contact_time=None)
    assert any("never touched" in w for w in untouched.warnings)
    s = untouched.summary()
    assert s["first_contact_time"] is None and s["last_contact_time"] is None


def test_the_tiny_scene_borrows_a_calibration_and_says_extrapolated(summary):
    # tiny's discretisation (2 layers, m 3.02, centre, mixed) is coarse's; its 20 mm span is not the paper's
    assert summary["residual_velocity_uncertainty"] > 0.0
    assert "calibrated" in summary["uncertainty_method"] and "extrapolated" in summary["uncertainty_method"]


def test_history_columns_and_their_units(r):
    h = r.history
    assert isinstance(h, History) and tuple(h.columns) == HISTORY_FIELDS
    assert all(h[k].dtype == np.float64 and len(h[k]) == len(h) for k in HISTORY_FIELDS)
    scene, m = r.scene, r.scene.projectile.mass
    assert h["time"][0] == 0.0 and np.all(np.diff(h["time"]) > 0) and h["time"][-1] == pytest.approx(r.simulated_time)
    assert h["tip_z"][0] == scene.plate.thickness and h["velocity"][0] == 150.0
    # energies of the whole plate and projectile (J), though a quarter model ran
    e0 = 0.5 * m * 150.0**2
    assert h["ke_projectile"][0] == pytest.approx(e0, rel=1e-15)
    np.testing.assert_allclose(h["ke_projectile"], 0.5 * m * h["velocity"] ** 2, rtol=1e-12)
    terms = ("ke_projectile", "ke_plate", "elastic", "plastic", "broken", "contact_loss")
    total = sum(h[k] for k in terms)
    np.testing.assert_allclose(h["balance_error"], np.abs(e0 - total) / e0, rtol=1e-9, atol=1e-15)
    assert r.energy_balance_error == h["balance_error"][-1]
    # dissipation only accumulates (plastic flow and broken bonds are never undone)
    assert np.all(np.diff(h["plastic"]) >= 0) and np.all(np.diff(h["broken"]) >= 0)
    assert np.all(h["ke_plate"] >= 0) and np.all(h["elastic"] >= 0)


def test_discretisation_of_a_brittle_scene_has_no_break_energy(r):
    scene = r.scene.model_copy(update={"material": r.scene.material.model_copy(update={"bond_law": "brittle"})})
    d = discretisation(scene, "quarter", None)
    assert d["bond_law"] == "brittle" and "ultimate_stretch" not in d and "fracture_energy" not in d
    assert d["registration"] == [0.0, 0.0]
    assert d["horizon"] == scene.horizon
    g = discretisation(r.scene, "quarter", 0.03)["fracture_energy"]
    m = r.scene.material
    assert g == ductile_fracture_energy(bulk_modulus(m.youngs_modulus, m.poisson_ratio), r.scene.horizon,
                                        m.yield_stretch, 0.03)
    assert math.isfinite(g) and g > 0


def test_result_is_frozen(r):
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.residual_velocity = 0.0  # type: ignore[misc]
    assert isinstance(r, Result)


def test_a_perforation_near_the_ballistic_limit_warns(r):
    v0 = r.scene.projectile.impact_velocity
    far = dataclasses.replace(r, outcome="perforated", decided=True, residual_velocity=0.9 * v0)
    near = dataclasses.replace(r, outcome="perforated", decided=True, residual_velocity=0.2 * v0)
    assert not any("ballistic limit" in w for w in far.warnings)
    assert any("ballistic limit" in w for w in near.warnings)
    assert "ballistic limit" in near.summary()["uncertainty_method"]


def test_an_energy_error_over_the_default_guard_is_a_warning_where_the_guard_was_raised():
    # the brittle law on tiny at dt_safety 0.8 closes its ledger to ~4.6 % (0.95 % at dt_safety 0.2),
    # which the default guard (1 %) would stop; raised to 20 %, the run ends and must say so
    from engine import preset, simulate

    r = simulate(preset("tiny", nose="conical", impact_velocity=20.0,
                        material={"bond_law": "brittle"}, numerics={"max_energy_error": 0.2, "threads": 1}))
    assert r.energy_balance_error_max > 0.01
    w = [x for x in r.warnings if x.startswith("the energy balance error reached")]
    assert len(w) == 1 and "numerics.max_energy_error is 0.2" in w[0], r.warnings


def test_a_plug_as_wide_as_the_free_span_and_a_one_layer_sheet_are_warned():
    # tiny's 20 mm span under the 13 mm blunt nose at 150 m/s: the "plug" is the whole span (sheared at
    # the clamp); on the 40 mm coarse span it is the disc under the nose. Both perforate.
    from engine import preset, simulate

    clamp = simulate(preset("tiny", nose="blunt", impact_velocity=150.0, numerics={"threads": 1}))
    f = clamp.failure
    assert clamp.perforated and f["plug_diameter"] > clamp.scene.plate.span_diameter - 2 * clamp.scene.horizon
    assert any(w.startswith("the plug spans") and "sheared at the clamped rim" in w for w in clamp.warnings)
    open_ = simulate(preset("coarse", nose="blunt", impact_velocity=150.0, numerics={"threads": 1}))
    assert open_.perforated and open_.failure["plug_diameter"] < 0.5 * open_.scene.plate.span_diameter
    assert not any(w.startswith("the plug spans") for w in open_.warnings)
    # a 0.5 mm sheet on tiny's 0.5 mm spacing: one plane of points
    thin = simulate(preset("tiny", impact_velocity=20.0, plate={"thickness": 5e-4}, numerics={"threads": 1}))
    assert thin.scene.layers == 1 and any(w.startswith("one layer of points") for w in thin.warnings)
    assert not any(w.startswith("one layer of points") for w in open_.warnings)
