"""Numerical hard cases: the scenes a user pushes the engine into (600 m/s on every nose, a 20 degree
cone, 1 and 2 layers through the thickness, a 3 g projectile, a 3 mm plate, both sides of the
ballistic limit, the time step at and past its stable bound, float64 against the default mixed
precision, 1 against 2 threads), each checked for what a silent wrong answer would break: a
finite history, the energy ledger, 0 <= v_r <= v0, an outcome that agrees with the contact history,
momentum (what the projectile lost is the contact impulse booked) and the thread count's
indifference. The same cases, on the standard grid too and with their time-step sensitivity:
`pdimpact bench --stability` (docs/stability.md).

All on the `coarse` lattice (dx = 0.5 mm, 2 layers, horizon 2 x 0.754 mm, quarter model where the
case allows) with a 20 mm span (the tiny preset's: the 13 mm projectile must be smaller than the span,
and the presets' 40 mm plate costs 3.5 x the points), at 1 thread but for the thread test. Each
simulation runs once (module-scoped cache). The file takes ~2.5 minutes on the shared 2-core machine
with a warm Numba cache; the float64 case compiles its kernels when no other test has (~2 minutes).
"""
import dataclasses

import numpy as np
import pytest

from engine import SceneError, SimulationError, preset, run_model, simulate
from engine.model import build_model, stable_dt_bound
from engine.solver.stop_rule import REBOUND_FRACTION

SPAN = 0.02  # m
# numerics every case shares: no snapshots (nothing here reads them), few history rows (a row costs a
# ledger pass: fewer rows, fewer chunks: 4.6 s against 8.8 s for hemispherical 600 m/s here), and 1
# thread unless the case sets them (on a loaded 2-core machine a 2-thread run of these small models
# waits on its slower thread: ~2x slower; simulate sets Numba's thread count only when the scene
# names one, so it is named on every run)
NUMERICS = {"snapshots": 0, "history_points": 60, "threads": 1}

# The ballistic limit of coarse hemispherical on this 20 mm span, bisected once by hand (offline,
# 2026-12-16) on scene(v=...): 40 m/s rebounded (after 0.74 ms, 11 151 steps), 60 perforated
# (v_r 43.3 m/s), then 50 (26.5), 45 (20.5) and 42 m/s (11.9) perforated: the limit lies in
# (40, 42] m/s; Lambert-Jonas, v_r = sqrt(v^2 - v_bl^2), puts it at 40.3 from the 42 m/s run.
# (The older test_stop_rule's 39 m/s case is the 40 mm plate, whose limit is lower.)
LIMIT_BELOW, LIMIT_ABOVE = 40.0, 42.0

# Energy bound of every case: the scene's guard numerics.max_energy_error = 0.01 stops a run above it
# (so a finished run is within it by construction). The error is relative to the impact energy E0:
# these runs reach 1e-4 to 6e-4 of it, but the 3 g projectile (E0 = 15 J, a tenth of the others at
# 100 m/s) reaches 3.7e-3 (measured); 5e-3, half the guard, asserts every case stays clear of it.
ENERGY_BOUND = 5e-3
# Momentum: the history's contact force is the booked contact impulse per interval (its mean over the
# interval), and nothing else acts on the projectile; sum(F dt) against M (v0 - v_end) closes to
# rounding (measured ~3e-14 relative).
MOMENTUM_RTOL = 1e-9


def scene(nose="hemispherical", v=180.0, plate=None, projectile=None, numerics=None):
    return preset("coarse", nose=nose, impact_velocity=v, plate={"span_diameter": SPAN, **(plate or {})},
                  projectile=projectile or {}, numerics={**NUMERICS, **(numerics or {})})


CASES = {
    "hemispherical 600": dict(nose="hemispherical", v=600.0),
    "conical 600": dict(nose="conical", v=600.0),
    "blunt 600": dict(nose="blunt", v=600.0),
    # the slender cone's 37 mm long nose: 4 300 steps, the longest run here but the limit ones
    "cone 20 deg 150": dict(nose="conical", v=150.0, projectile={"cone_angle_deg": 20.0}),
    "1 layer": dict(numerics={"dx": 1e-3, "horizon": 3.015e-3}),  # coarse's m = 3.015 at dx = thickness
    "2 layers": dict(),  # the coarse lattice itself: dx = thickness / 2, horizon 3.015 dx
    "3 g projectile": dict(v=100.0, projectile={"mass": 0.003}),
    "3 mm plate 100": dict(v=100.0, plate={"thickness": 3e-3}),
    "3 mm plate 180": dict(v=180.0, plate={"thickness": 3e-3}),
    "below the limit": dict(v=LIMIT_BELOW),
    "above the limit": dict(v=LIMIT_ABOVE),
    "float64": dict(numerics={"precision": "float64"}),
    "2 threads": dict(numerics={"threads": 2}),
}
# what each case must end as ('stopped': rebounded or embedded)
EXPECTED = {
    "hemispherical 600": "perforated", "conical 600": "perforated", "blunt 600": "perforated",
    "cone 20 deg 150": "perforated", "1 layer": "perforated", "2 layers": "perforated",
    "3 g projectile": "stopped", "3 mm plate 100": "stopped", "3 mm plate 180": "perforated",
    "below the limit": "stopped", "above the limit": "perforated", "float64": "perforated", "2 threads": "perforated",
}


_RUNS: dict = {}


def run(s):
    """simulate(s), once per scene in this module (the '2 layers' case is the base run)."""
    key = s.canonical_json()
    if key not in _RUNS:
        _RUNS[key] = simulate(s)
    return _RUNS[key]


# No case needs the slow mark: the longest, either side of the ballistic limit, ride the sheet for
# 0.5-0.75 ms (7 500-11 000 steps), 20-45 s each here at 1 thread.
@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    return request.param, run(scene(**CASES[request.param]))


@pytest.fixture(scope="module")
def base():
    """Hemispherical 180 m/s, the default mixed precision at 1 thread (the '2 layers' case's scene)."""
    return run(scene())


def test_history_is_finite(case):
    _, r = case
    for name, col in r.history.columns.items():
        assert np.all(np.isfinite(col)), name
    assert np.isfinite(r.residual_velocity) and np.isfinite(r.energy_balance_error_max)


def test_energy_ledger_closes(case):
    _, r = case
    assert 0.0 <= r.energy_balance_error_max <= ENERGY_BOUND
    assert np.max(r.history["balance_error"]) <= r.energy_balance_error_max


def test_residual_velocity_within_zero_and_impact_speed(case):
    _, r = case
    v0 = r.scene.projectile.impact_velocity
    assert 0.0 <= r.residual_velocity <= v0
    assert np.all(r.history["velocity"] <= v0 + 1e-9)  # contact only pushes the projectile back


def test_outcome_agrees_with_the_contact_history(case):
    name, r = case
    assert r.decided, f"{name}: undecided at the cap"
    assert r.first_contact_time is not None and r.first_contact_time <= r.last_contact_time
    if r.perforated:
        assert r.decided_time >= r.last_contact_time
        assert r.residual_velocity == pytest.approx(r.history["velocity"][-1], abs=0)
        assert r.history["tip_z"][-1] < 0.0
    else:
        assert r.outcome in ("rebounded", "embedded") and r.residual_velocity == 0.0
        if r.outcome == "rebounded":  # moving back faster than the rule's fraction of the impact speed
            assert r.history["velocity"][-1] < -REBOUND_FRACTION * r.scene.projectile.impact_velocity
    expected = EXPECTED[name]
    assert (r.perforated if expected == "perforated" else not r.perforated), (name, r.outcome)


def test_momentum_lost_is_the_contact_impulse(case):
    _, r = case
    h = r.history
    impulse = float(np.sum(h["contact_force"][1:] * np.diff(h["time"])))  # whole projectile, N s
    lost = r.scene.projectile.mass * (r.scene.projectile.impact_velocity - h["velocity"][-1])
    assert impulse > 0.0
    assert impulse == pytest.approx(lost, rel=MOMENTUM_RTOL)


def test_600_m_s_loses_little_speed_on_every_nose():
    # at 600 m/s the sheet takes 2-4 % of the speed (here 14.4 / 15.6 / 21.6 m/s; the 40 mm plate on
    # older main: 585.7 / 584.7 / 578.4 m/s); the blunt nose shears a plug and loses the most
    drop = {n: run(scene(**CASES[f"{n} 600"])).velocity_drop for n in ("hemispherical", "conical", "blunt")}
    assert all(5.0 < d < 40.0 for d in drop.values()), drop
    assert drop["blunt"] > max(drop["hemispherical"], drop["conical"]), drop


def test_one_and_two_threads_give_the_same_answer(base):
    # a colour's blocks are split among threads with no shared accumulators and every sum a thread
    # makes runs in a fixed order (docs/performance.md), so the thread count must not move the
    # answer: bit-identical, the whole velocity history
    r = run(scene(**CASES["2 threads"]))
    assert r.n_steps == base.n_steps
    assert r.residual_velocity == base.residual_velocity
    assert np.array_equal(r.history["velocity"], base.history["velocity"])


def test_float64_against_mixed_precision(base):
    # mixed stores the bond weights in float32 (each bond's stiffness perturbed by <= 6e-8 of itself):
    # measured 2.4e-8 m/s apart here; a bond break moved by one step would show as ~1e-2 m/s, so
    # 0.01 m/s (1/240 of coarse's stated uncertainty, 2.4 m/s) allows that and nothing more
    r = run(scene(**CASES["float64"]))
    assert r.outcome == base.outcome and r.n_steps == base.n_steps
    assert r.residual_velocity == pytest.approx(base.residual_velocity, abs=0.01)


def test_dt_just_inside_the_stable_bound_runs(base):
    s = scene()
    bound = stable_dt_bound(s)
    r = simulate(scene(numerics={"dt": 0.95 * bound}))
    assert r.dt == pytest.approx(0.95 * bound, rel=1e-12) and r.dt_stable >= 0.95 * bound
    assert np.all(np.isfinite(r.history["velocity"])) and r.energy_balance_error_max <= ENERGY_BOUND
    assert r.outcome == base.outcome and r.decided
    # the default dt is 0.8 of the bound: the time step moves the drop by far less than the
    # discretisation's stated uncertainty (coarse: 2.4 m/s)
    assert r.residual_velocity == pytest.approx(base.residual_velocity, abs=1.0)


def test_dt_past_the_stable_bound_is_refused():
    bound = stable_dt_bound(scene())
    with pytest.raises(SceneError, match="numerics.dt"):
        build_model(scene(numerics={"dt": 1.05 * bound}))


def test_a_forced_dt_past_the_bound_is_stopped_by_a_guard():
    # past check_time_step: the model is built, then its dt replaced; at twice the bound the run must
    # stop with SimulationError (here the energy guard, 0.0127 at step 30), never return
    s = scene()
    model = build_model(s)
    with pytest.raises(SimulationError):
        run_model(dataclasses.replace(model, dt=2.0 * model.dt_stable))


def test_a_forced_dt_the_guards_let_through_gives_the_same_answer(base):
    # the Silling-Askari bound is a sufficient condition: forced to 1.5 x it the run is still stable
    # (172.90 against 172.87 m/s; 1.7 x: 172.96; 1.8 x and over: stopped by the energy guard). What
    # the guards let through must not be garbage: within the coarse stated uncertainty's fifth
    s = scene()
    model = build_model(s)
    r = run_model(dataclasses.replace(model, dt=1.5 * model.dt_stable))
    assert np.all(np.isfinite(r.history["velocity"])) and r.energy_balance_error_max <= ENERGY_BOUND
    assert r.outcome == base.outcome
    assert r.residual_velocity == pytest.approx(base.residual_velocity, abs=0.5)


@pytest.mark.parametrize("name, chunks", [("blunt 600", 4), ("3 g projectile", 14)])
def test_the_stepper_books_the_impulse_the_projectile_lost(name, chunks):
    # the same balance straight from the projectile's state (Body.state P_IMPULSE, the model's share of
    # the projectile), without the history's chunks: through the plug (blunt 600 m/s) and the rebound
    # (3 g: the contact turns the projectile round)
    import numba

    from engine.solver.state import P_IMPULSE
    from engine.solver.stepper import Stepper

    threads = numba.get_num_threads()
    numba.set_num_threads(1)  # as the scenes here name (the Stepper does not set it); restored below
    try:
        s = scene(**CASES[name])
        model = build_model(s)
        stepper = Stepper(model)
        v0 = s.projectile.impact_velocity
        for _ in range(chunks):  # past the perforation (290 steps) / the rebound (1 270 steps)
            stepper.advance(100)
            lost = model.model_mass * (v0 - stepper.speed)
            assert stepper.body.state[P_IMPULSE] == pytest.approx(lost, rel=MOMENTUM_RTOL, abs=1e-15)
        assert stepper.body.state[P_IMPULSE] > 0.0
    finally:
        numba.set_num_threads(threads)
