"""Oblique impact (projectile.obliquity_deg): the normal-impact path is untouched, a 30 degree
perforation closes its momentum balance in x, y and z and its energy ledger, the sheet only takes
lateral speed away, a half model about y = 0 gives the full model's answer, and the scene refuses
what it cannot model."""
import math

import numpy as np
import pytest

from engine import preset, simulate
from engine import scene as scene_mod
from engine.errors import SimulationError
from engine.model import build_model
from engine.physics.nose import HEMISPHERICAL, nose_length
from engine.scene import Scene, lateral_drift, resolve_symmetry, with_overrides
from engine.solver import state as S
from engine.solver import stop_rule
from engine.solver.contact import contact as contact_kernel
from engine.solver.state import Body, Field, Scratch
from engine.solver.stepper import Stepper

# Round-off bound of the momentum balance, relative to M |V0|: each component sums ~1e4 point
# momenta and ~1e3 steps of the clamp's summed force, every term rounded at ~1e-16 of the largest,
# so the sums close to ~1e-13 at worst (measured 1e-15); a physics term left out (one step's
# contact impulse, ~1e-4 M V0; the clamp's reaction, ~3e-2 M V0) is far above it.
MOMENTUM_TOL = 1e-10

# A tiny lattice (dx = 0.5 mm, two layers) on the paper's 40 mm span: the 20 mm span of the tiny
# preset has no room for the 13 mm projectile's lateral drift at 30 degrees (the scene refuses it,
# test_a_drift_into_the_clamp_is_refused). 200 m/s perforates in ~1100 steps, ~2 s on one thread.
OBLIQUE = {"plate": {"span_diameter": 0.04}, "projectile": {"obliquity_deg": 30.0}, "numerics": {"threads": 1}}


def oblique_scene(symmetry: str = "full", v: float = 200.0) -> Scene:
    return with_overrides(preset("tiny", nose="hemispherical", impact_velocity=v),
                          {**OBLIQUE, "numerics": {"threads": 1, "symmetry": symmetry}})


@pytest.fixture(scope="module")
def oblique_full():
    return simulate(oblique_scene("full"))


# --- the normal impact is unchanged ------------------------------------------------------------

def test_an_explicit_zero_obliquity_runs_the_default_path_bit_for_bit(tiny_hemi_150):
    zero = with_overrides(tiny_hemi_150.scene, {"projectile": {"obliquity_deg": 0.0}})
    assert zero == tiny_hemi_150.scene and zero.scene_hash() == tiny_hemi_150.scene.scene_hash()
    r = simulate(zero)
    assert r.residual_velocity == tiny_hemi_150.residual_velocity and r.n_steps == tiny_hemi_150.n_steps
    for k in tiny_hemi_150.history.columns:
        np.testing.assert_array_equal(r.history[k], tiny_hemi_150.history[k])
    assert r.final_velocity == (0.0, 0.0, -r.residual_velocity)


def test_a_normal_impact_keeps_the_hash_it_had_before_the_field():
    # pinned from main before obliquity_deg existed (8ee2769): stored runs are found by this hash
    assert preset("tiny", nose="hemispherical", impact_velocity=100.0).scene_hash() == "e03e18e591296c29"
    tilted = with_overrides(preset("tiny"), {"plate": {"span_diameter": 0.04}, "projectile": {"obliquity_deg": 30.0}})
    assert "obliquity_deg" in tilted.canonical_json()
    assert "obliquity_deg" not in preset("tiny").canonical_json()


def test_a_normal_impact_never_moves_its_axis_and_closes_axial_momentum():
    """A full model off the centre at 0 degrees: the lateral slots stay exactly 0 and the axis where
    it began (the projectile flies along z, as if guided), and the z-momentum balance closes."""
    scene = with_overrides(preset("tiny", impact_velocity=150.0), {"projectile": {"axis_x": 0.001},
                                                                   "numerics": {"threads": 1}})
    run = Stepper(build_model(scene))
    assert run.model.symmetry == "half" and run.body.lateral == 0
    axis = run.axis
    for _ in range(10):
        run.advance(40)
    s = run.body.state
    assert s[S.P_T_FIRST] >= 0.0  # it has touched the sheet
    assert (s[S.P_VX], s[S.P_VY], s[S.P_IMPULSE_X], s[S.P_IMPULSE_Y]) == (0.0, 0.0, 0.0, 0.0)
    assert run.axis == axis
    bal = run.momentum()
    assert bal["clamp"][2] != 0.0 and bal["error"][2] < MOMENTUM_TOL


# --- a 30 degree perforation ---------------------------------------------------------------------

def test_thirty_degrees_perforates_with_the_speed_as_residual_velocity(oblique_full):
    r = oblique_full
    assert r.symmetry == "full" and r.perforated and r.decided
    vx, vy, vz = r.final_velocity
    assert r.residual_velocity == pytest.approx(math.sqrt(vx * vx + vy * vy + vz * vz), rel=1e-15)
    assert r.residual_velocity < r.scene.projectile.impact_velocity
    # the outcome is judged on the normal component, which the history's velocity column holds
    assert r.history["velocity"][-1] == -vz
    # an obliquity with no y component and a lattice symmetric about y = 0: no y-velocity beyond
    # round-off (measured 4e-14 m/s)
    assert abs(vy) < 1e-9 * r.scene.projectile.impact_velocity


def test_thirty_degrees_conserves_momentum_in_all_three_components(oblique_full):
    bal = oblique_full.momentum
    v0 = oblique_full.scene.projectile.impact_velocity
    th = math.radians(30.0)
    M = oblique_full.scene.projectile.mass
    np.testing.assert_allclose(bal["initial"], [M * v0 * math.sin(th), 0.0, -M * v0 * math.cos(th)], rtol=1e-15)
    # the projectile lost x-momentum, and it went to the sheet and the clamped ring
    lost_x = bal["initial"][0] - bal["projectile"][0]
    assert lost_x > 1e-2 * bal["initial"][0]
    assert lost_x == pytest.approx(bal["plate"][0] - bal["clamp"][0], rel=1e-12 / 1e-2)
    assert abs(bal["clamp"][0]) > 1e-3 * bal["initial"][0]  # the clamp's share is real, not rounding
    assert max(bal["error"]) < MOMENTUM_TOL, bal


def test_thirty_degrees_keeps_the_energy_balance_within_the_guard(oblique_full):
    r = oblique_full
    assert r.energy_balance_error_max < r.scene.numerics.max_energy_error
    h = r.history
    # the projectile's kinetic energy is 1/2 M |V|^2: at t = 0 the whole impact energy
    assert h["ke_projectile"][0] == pytest.approx(0.5 * r.scene.projectile.mass * 200.0 ** 2, rel=1e-14)
    assert h["ke_projectile"][-1] == pytest.approx(0.5 * r.scene.projectile.mass * r.residual_velocity ** 2,
                                                   rel=1e-14)


def test_the_sheet_only_takes_lateral_speed_away():
    """At 30 degrees the lateral velocity stays positive, never exceeds its start by more than a
    trace and ends lower: the sheet drags the projectile back. Within a 10-step chunk it may gain a
    little (a point relocated onto the nose's trailing side pushes it forward: measured 2.2e-4 m/s
    in the chunk of first contact, 2e-6 of V_x; 1e-5 is the bound)."""
    run = Stepper(build_model(oblique_scene("half")))
    vx0 = run.velocity[0]
    vx = [vx0]
    while run.steps < 1070:  # the perforation of oblique_full
        run.advance(10)
        vx.append(run.velocity[0])
    vx = np.array(vx)
    assert np.all(vx > 0.0) and vx.max() < vx0 * (1.0 + 1e-5)
    assert vx[-1] < vx0 - 1.0  # measured 93.9 of 100 m/s
    assert np.max(np.diff(vx)) < 1e-5 * vx0
    assert run.axis[0] > 0.5 * vx[-1] * run.time  # the axis moved with it
    # the scene's drift estimate bounds the run it admitted (else the guard, not the check, stops it)
    assert run.axis[0] < lateral_drift(run.model.scene)


def test_a_half_model_about_y0_gives_the_full_models_answer(oblique_full):
    """The oblique velocity lies in the plane y = 0, so the half model is exact: the same outcome,
    steps and residual velocity to summation-order round-off (measured 1e-15 relative)."""
    half = simulate(oblique_scene("half"))
    assert half.symmetry == "half" and half.outcome == oblique_full.outcome and half.n_steps == oblique_full.n_steps
    assert half.residual_velocity == pytest.approx(oblique_full.residual_velocity, rel=1e-9)
    assert half.final_velocity[0] == pytest.approx(oblique_full.final_velocity[0], rel=1e-9)
    assert half.final_velocity[1] == 0.0  # the mirror cancels the y-impulse: never booked
    assert max(half.momentum["error"]) < MOMENTUM_TOL


def test_the_contact_kernel_exchanges_all_three_components():
    """One contact step of a projectile moving along +x and -z: the points' momentum gain is the
    projectile's loss in x, y and z (lateral = 2); with lateral = 0 its x, y velocity is untouched."""
    rng = np.random.default_rng(11)
    n, dt, m_pt, M, R = 300, 1e-8, 1e-7, 0.03, 0.0065
    x = np.array([rng.uniform(-R, R, n), rng.uniform(-R, R, n), rng.uniform(-0.002, 0.004, n)])
    for lateral in (2, 0):
        u, v = np.zeros((3, n)), rng.normal(scale=5.0, size=(3, n))
        a = rng.normal(scale=1e6, size=(3, n))
        proj = S.body_state(0.0, 150.0, (0.0, 0.0), 30.0)
        vel0 = proj[[S.P_VX, S.P_VY, S.P_VZ]].copy()
        p0 = m_pt * v.sum(axis=1)
        field = Field(x, u, u, v, np.zeros_like(v), np.ones(n, np.uint8))
        scratch = Scratch(np.arange(n, dtype=np.int64), np.zeros(n, np.int64), np.zeros((3, n)), a)
        assert contact_kernel(field, scratch, Body(proj, M, HEMISPHERICAL, R, 1.0, 0.0, lateral), m_pt, dt) > 10
        gain = m_pt * v.sum(axis=1) - p0
        loss = M * (vel0 - proj[[S.P_VX, S.P_VY, S.P_VZ]])
        assert np.all(gain != 0.0)
        if lateral:
            np.testing.assert_allclose(loss, gain, rtol=1e-12)
            assert proj[S.P_IMPULSE_X] == pytest.approx(-gain[0], rel=1e-12)
        else:
            assert loss[2] == pytest.approx(gain[2], rel=1e-12) and loss[0] == loss[1] == 0.0


def test_the_contact_loss_uses_the_full_velocity_vector():
    """D = J . (V_bar - v^n - J/(2m)) with the projectile's full velocity: a point at rest off the axis,
    just inside a hemispherical nose moving (V_x, 0, V_z), is pushed out along x and z; its loss
    differs from the axial-only term J_z V_bar_z by J_x V_bar_x, which the test tells apart."""
    dt, m_pt, M, R = 1e-8, 1e-9, 1e3, 0.0065  # M >> m: V_bar is V to 1e-12
    proj = S.body_state(0.0, 100.0, (0.0, 0.0), 30.0)
    x = np.array([[0.5 * R], [0.0], [R - math.sqrt(R * R - 0.25 * R * R) + 2e-6]])  # 2 um inside the sphere
    u, v, a = np.zeros((3, 1)), np.zeros((3, 1)), np.zeros((3, 1))
    field = Field(x, u, u, v, np.zeros_like(v), np.ones(1, np.uint8))
    scratch = Scratch(np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros((3, 1)), a)
    vel = proj[[S.P_VX, S.P_VY, S.P_VZ]].copy()
    assert contact_kernel(field, scratch, Body(proj, M, HEMISPHERICAL, R, 1.0, 0.0, 2), m_pt, dt) == 1
    J = m_pt * v[:, 0]  # v^n = 0 (at rest, a = 0): v now is the relocation's dv
    assert J[0] > 0.0 and J[2] < 0.0  # pushed out of the sphere: away from the axis (+x) and ahead (-z)
    vbar = 0.5 * (vel + proj[[S.P_VX, S.P_VY, S.P_VZ]])
    full = J @ (vbar - 0.5 * J / m_pt)
    axial = J[2] * vbar[2] - J @ (0.5 * J / m_pt)
    assert abs(full - axial) > 0.1 * abs(full)
    assert proj[S.P_LOSS] == pytest.approx(full, rel=1e-12)


# --- what the scene refuses ---------------------------------------------------------------------

def test_auto_symmetry_picks_the_half_model_and_a_quarter_is_refused():
    tilted = oblique_scene("auto")
    assert resolve_symmetry(tilted) == "half"
    with pytest.raises(ValueError, match=r"numerics\.symmetry 'quarter' with projectile\.obliquity_deg"):
        oblique_scene("quarter")
    # off y = 0 the full model, as for a normal impact
    off = with_overrides(tilted, {"projectile": {"axis_y": 0.001}})
    assert resolve_symmetry(off) == "full"


@pytest.mark.parametrize("angle", [-1.0, 60.5, 90.0])
def test_an_obliquity_out_of_range_is_refused(angle):
    with pytest.raises(ValueError, match="obliquity_deg"):
        with_overrides(preset("tiny"), {"plate": {"span_diameter": 0.1}, "projectile": {"obliquity_deg": angle}})


def test_a_drift_into_the_clamp_is_refused():
    # the tiny preset's 20 mm span: the 13 mm projectile drifts ~6 mm at 30 degrees, 2 mm are free
    with pytest.raises(ValueError, match=r"projectile\.obliquity_deg \(30 deg\).*drifts"):
        with_overrides(preset("tiny"), {"projectile": {"obliquity_deg": 30.0}})
    # moving the impact point towards -x makes room, but not past the clamp at the start
    with pytest.raises(ValueError, match=r"projectile\.axis_x/axis_y \(-0\.005"):
        with_overrides(preset("tiny"), {"projectile": {"obliquity_deg": 30.0, "axis_x": -0.005}})


def test_the_drift_guard_stops_a_run_whose_section_reaches_the_clamp():
    run = Stepper(build_model(oblique_scene("half")))
    run.advance(5)
    run.check(None)  # where it starts: fine
    run.body.state[S.P_AXIS_X] = 0.014  # 14 + 6.5 mm > 20 - 1.5 mm: within a horizon of the clamp
    with pytest.raises(SimulationError, match="drifted"):
        run.check(None)


def test_the_scenes_drift_estimate_uses_the_engines_nose_length_and_margins():
    for nose, angle in (("hemispherical", 90.0), ("conical", 60.0), ("blunt", 90.0)):
        s = with_overrides(preset("tiny"), {"plate": {"span_diameter": 0.1},
                                            "projectile": {"nose": nose, "cone_angle_deg": angle,
                                                           "obliquity_deg": 20.0}})
        p = s.projectile
        th = math.radians(20.0)
        depth = nose_length(nose, 0.5 * p.diameter, angle) + s.plate.thickness + stop_rule._TRAVEL_MARGIN
        expected = math.tan(th) * depth + 2 * stop_rule.QUIET_WINDOW * p.impact_velocity * math.sin(th)
        assert lateral_drift(s) == pytest.approx(expected, rel=1e-14)
    assert (scene_mod.TRAVEL_MARGIN, scene_mod.QUIET_WINDOW) == (stop_rule._TRAVEL_MARGIN, stop_rule.QUIET_WINDOW)
