"""Outcomes on tiny plates, determinism, and quarter-vs-full symmetry."""
import numpy as np
import pytest

from engine import preset, run_model, simulate
from engine.model import build_model


@pytest.mark.parametrize("nose", ["hemispherical", "conical", "blunt"])
def test_fast_projectile_perforates_and_slows(nose):
    r = simulate(preset("tiny", nose=nose, impact_velocity=300.0))
    assert r.outcome == "perforated" and r.perforated and r.decided
    assert 0.0 < r.residual_velocity < 300.0
    assert r.residual_velocity == pytest.approx(r.history["velocity"][-1])
    assert r.max_damage > 0.5
    # the velocity never rises during the impact (the sheet only resists)
    assert np.all(np.diff(r.history["velocity"]) <= 1e-9)


@pytest.mark.parametrize("nose", ["hemispherical", "blunt"])
def test_slow_projectile_does_not_perforate(nose):
    r = simulate(preset("tiny", nose=nose, impact_velocity=15.0))
    assert r.outcome in ("embedded", "rebounded") and not r.perforated
    assert r.residual_velocity == 0.0
    assert r.history["velocity"].min() < 15.0 * 0.5  # it was really stopped by the sheet


def test_same_scene_same_result_twice(tiny_hemi_150):
    again = simulate(tiny_hemi_150.scene)
    for k, col in tiny_hemi_150.history.columns.items():
        np.testing.assert_array_equal(col, again.history[k], err_msg=k)
    np.testing.assert_array_equal(tiny_hemi_150.snapshots[-1].damage, again.snapshots[-1].damage)
    assert again.summary()["scene_hash"] == tiny_hemi_150.summary()["scene_hash"]


def with_precision(scene, precision):
    return scene.model_copy(update={"numerics": scene.numerics.model_copy(update={"precision": precision})})


def test_quarter_model_matches_full_model(tiny_hemi_150):
    assert tiny_hemi_150.symmetry == "quarter"  # auto picks the quarter model for a normal impact
    scene = tiny_hemi_150.scene
    assert scene.numerics.precision == "mixed"  # the default
    quarter = tiny_hemi_150
    full = run_model(build_model(scene, "full"))
    assert full.n_points == 4 * quarter.n_points
    # mirror ghosts reproduce the full lattice exactly (a ghost pair's float32 weight is its mirror
    # image's); only the summation order differs
    assert full.residual_velocity == pytest.approx(quarter.residual_velocity, rel=1e-9)
    assert full.history["plastic"][-1] == pytest.approx(quarter.history["plastic"][-1], rel=1e-6)


def test_snapshots_and_history_shapes(tiny_hemi_150):
    r = tiny_hemi_150
    assert 1 <= len(r.snapshots) <= r.scene.numerics.snapshots + 1
    times = [s.time for s in r.snapshots]
    assert times == sorted(times) and times[-1] == pytest.approx(r.simulated_time)
    for s in r.snapshots:
        assert s.position.shape == (r.n_points, 3) and s.damage.shape == (r.n_points,)
        assert np.all((s.damage >= 0) & (s.damage <= 1))
    assert len(r.history) >= 10


@pytest.fixture(scope="module")
def tiny_hemi_150_float64(tiny_hemi_150):
    return simulate(with_precision(tiny_hemi_150.scene, "float64"))


def test_mixed_precision_stays_within_the_error_budget_on_tiny(tiny_hemi_150, tiny_hemi_150_float64):
    r64 = tiny_hemi_150_float64
    assert r64.outcome == tiny_hemi_150.outcome
    # the performance issue's budget, 0.5 % (measured 2e-4 at worst on the standard plate)
    assert tiny_hemi_150.residual_velocity == pytest.approx(r64.residual_velocity, rel=5e-3)
    assert tiny_hemi_150.residual_velocity != r64.residual_velocity  # really ran in the other precision
    assert abs(tiny_hemi_150.energy_balance_error - r64.energy_balance_error) < 1e-3


def test_mixed_precision_stores_only_the_bond_weights_in_float32(tiny_hemi_150):
    from engine.solver.stepper import Stepper

    run = Stepper(build_model(tiny_hemi_150.scene))
    f, b = run.field, run.bonds
    assert b.w.dtype == np.float32
    assert b.sp.dtype == f.u.dtype == f.uc.dtype == f.a.dtype == run.stencil().xi.dtype == np.float64
    assert f.uc is f.u


def test_float32_bonds_stay_within_the_error_budget_on_tiny(tiny_hemi_150_float64):
    r64 = tiny_hemi_150_float64
    r32 = simulate(with_precision(r64.scene, "float32"))
    assert r32.outcome == r64.outcome
    # the performance issue's budget, 0.5 % (measured 0.008 % here; it fails at dx = 0.2 mm on the
    # standard plate, -2.4 %, which is why float32 is not the default)
    assert r32.residual_velocity == pytest.approx(r64.residual_velocity, rel=5e-3)
    assert r32.residual_velocity != r64.residual_velocity  # really ran in the other precision
    assert r32.energy_balance_error < 0.01


def test_square_span_quarter_matches_full():
    scene = preset("tiny", nose="conical", impact_velocity=200.0, plate={"span_shape": "square"})
    quarter = simulate(scene)
    full = run_model(build_model(scene, "full"))
    assert quarter.symmetry == "quarter" and quarter.outcome == full.outcome == "perforated"
    assert quarter.residual_velocity == pytest.approx(full.residual_velocity, rel=1e-9)
    # a square of side D holds more material than the disc of diameter D: 4/pi more points
    disc = build_model(preset("tiny", nose="conical", impact_velocity=200.0), "full")
    assert full.n_points > disc.points.material.size * 1.2


def test_brittle_bonds_break_without_plastic_work():
    r = simulate(preset("tiny", nose="hemispherical", impact_velocity=150.0, material={"bond_law": "brittle"}))
    assert r.outcome == "perforated" and 0 < r.residual_velocity < 150.0
    assert r.history["plastic"][-1] == 0.0 and r.history["broken"][-1] > 0.0
    assert np.max(r.history["balance_error"]) < 0.02


def test_half_model_matches_full_model():
    # a lattice shifted along x keeps one mirror plane, y = 0: auto runs half of the plate
    scene = preset("tiny", nose="hemispherical", impact_velocity=150.0, numerics={"registration": [0.3, 0.0]})
    half = simulate(scene)
    full = run_model(build_model(scene, "full"))
    assert half.symmetry == "half" and full.n_points == 2 * half.n_points
    # mirror ghosts reproduce the full lattice; only the summation order differs (measured 6e-16)
    assert half.residual_velocity == pytest.approx(full.residual_velocity, rel=1e-9)
    assert half.history["plastic"][-1] == pytest.approx(full.history["plastic"][-1], rel=1e-6)
    assert half.decided_time == pytest.approx(full.decided_time)
