"""The model (engine/model.py): a scene discretised and checked. Its stable time step against an
independent computation, the symmetry shares, the constants handed to the kernels."""
import dataclasses
import math

import numpy as np
import pytest

from engine import SceneError, preset
from engine.discretization.lattice import FREE
from engine.model import build_model, check_impact, check_time_step, lowest_impact_velocity, scene_constants, stable_dt
from engine.physics.bond_law import NEVER_YIELDS
from engine.physics.constants import BRITTLE, DUCTILE


@pytest.fixture(scope="module")
def tiny():
    """The tiny preset's model (quarter plate, 2 layers, m = 3.015)."""
    return build_model(preset("tiny", nose="hemispherical", impact_velocity=150.0))


def dt_per_node(model):
    """Silling & Askari (2005): dt_i = sqrt(2 rho / sum_j c_ij V_j / |xi_ij|), with c_ij V_j the
    bond weight (micromodulus, partner volume, partial volume and surface correction), in numpy."""
    p, b = model.points, model.bonds
    owner = np.repeat(np.arange(len(p.kind)), np.diff(b.start))
    s = np.bincount(owner, weights=b.weight / b.offsets.length[b.koff], minlength=len(p.kind))
    with np.errstate(divide="ignore"):
        return np.sqrt(2.0 * model.scene.material.density / s)


def test_stable_dt_is_the_silling_askari_bound_over_the_free_points(tiny):
    dt = dt_per_node(tiny)
    # same sums in another order: rounding only
    assert tiny.dt_stable == pytest.approx(dt[tiny.points.kind == FREE].min(), rel=1e-12)
    assert stable_dt(tiny.points, tiny.bonds, tiny.scene.material.density) == tiny.dt_stable
    # clamped points never move and do not bound the step; they would not lower it anyway here
    assert dt[tiny.points.material].min() == pytest.approx(tiny.dt_stable, rel=1e-12)


def test_stable_dt_closed_form_without_surface_correction():
    """Without the surface correction every bond carries the bulk factor g = 0.6 E / W_x, W_x the
    uniaxial-strain energy of a full family; the bound is then a sum over the stencil alone,
    taken at the layer with the fullest family (a free point of the tiny plate has its whole
    in-plane family: the clamp ring is as wide as the horizon)."""
    scene = preset("tiny", numerics={"surface_correction": False})
    model = build_model(scene)
    o, dx, delta = model.bonds.offsets, scene.effective_dx, scene.horizon
    K = scene.material.youngs_modulus / 1.5  # K = E / (3 (1 - 2 nu)), nu = 1/4
    c = 18.0 * K / (math.pi * delta**4)
    V = dx**3
    n4 = (o.xi[0] / o.length) ** 4
    g = 0.6 * scene.material.youngs_modulus / (0.25 * c * V * np.sum(o.volume_factor * o.length * n4))
    dz = o.ijk[:, 2]
    per_layer = [np.sum((o.volume_factor / o.length)[(iz + dz >= 0) & (iz + dz < scene.layers)])
                 for iz in range(scene.layers)]
    dt = math.sqrt(2.0 * scene.material.density / (g * c * V * max(per_layer)))
    assert model.dt_stable == pytest.approx(dt, rel=1e-12)  # the same sums, another order
    # every bond weight is c V_j (partial volume) g
    np.testing.assert_allclose(model.bonds.weight, c * V * o.volume_factor[model.bonds.koff] * g, rtol=1e-12)
    # g is the lattice's quadrature error of the continuum integral (1/4 c pi delta^4 / 5 = 0.6 E,
    # exactly 1 in the limit): the centre family misses the cells past delta, measured 1.17 at m = 3.015
    assert c * math.pi * delta**4 / 20 == pytest.approx(0.6 * scene.material.youngs_modulus, rel=1e-14)
    assert 1.0 < g < 1.25


def test_time_step_and_step_count(tiny):
    assert tiny.dt == pytest.approx(tiny.scene.numerics.dt_safety * tiny.dt_stable, rel=1e-15)
    assert tiny.scene.numerics.dt_safety == 0.8
    cap = tiny.scene.cap_time
    assert tiny.n_steps == math.ceil(cap / tiny.dt)
    assert (tiny.n_steps - 1) * tiny.dt < cap <= tiny.n_steps * tiny.dt
    safer = build_model(preset("tiny", numerics={"dt_safety": 0.4}))
    assert safer.dt_stable == tiny.dt_stable  # the bound belongs to the lattice, not to the safety factor
    assert safer.dt == pytest.approx(0.5 * tiny.dt, rel=1e-15)


def test_check_time_step_refuses_what_it_should():
    scene = preset("tiny", impact_velocity=1000.0)
    bound = 1e-7
    assert check_time_step(scene, bound) == pytest.approx(0.8 * bound)
    with pytest.raises(SceneError, match="numerics.dt .* above the stable bound"):
        check_time_step(preset("tiny", numerics={"dt": 2e-7}), bound)
    # 1000 m/s x 0.8e-6 s = 0.8 mm, over dx/4 = 0.125 mm: the projectile would cross a point in a step
    with pytest.raises(SceneError, match="projectile.impact_velocity .* dx/4"):
        check_time_step(scene, 1e-6)
    # an explicit dt under the bound is used as given
    assert check_time_step(preset("tiny", numerics={"dt": 5e-8}), bound) == 5e-8


@pytest.fixture(scope="module")
def tiny_models(tiny):
    return {"quarter": tiny, "half": build_model(tiny.scene, "half"), "full": build_model(tiny.scene, "full")}


@pytest.mark.parametrize("sym,share", [("quarter", 0.25), ("half", 0.5), ("full", 1.0)])
def test_a_mirror_model_holds_its_share(tiny_models, sym, share):
    model, full = tiny_models[sym], tiny_models["full"]
    assert model.symmetry == sym and model.share == share
    assert model.model_mass == pytest.approx(share * model.scene.projectile.mass, rel=1e-15)
    # mirror symmetry about both planes is exact on the lattice: points and directed bonds (a bond to
    # a ghost counts once, from its material end) split exactly
    assert len(model.points.material) * (1 / share) == len(full.points.material)
    assert model.n_bonds * (1 / share) == full.n_bonds
    assert model.n_bonds == len(model.bonds.nbr) == model.bonds.start[-1]
    # and the bound is the full plate's: ghosts give a point near a mirror plane its whole family
    assert model.dt_stable == pytest.approx(full.dt_stable, rel=1e-12)


def test_full_model_stores_each_pair_once(tiny_models):
    full = tiny_models["full"]
    assert 2 * np.count_nonzero(full.bonds.stencil_weight) == full.n_bonds


def test_auto_symmetry_follows_the_registration(tiny):
    assert tiny.symmetry == "quarter"  # the axis between four columns, on both mirror planes
    shifted_x = build_model(preset("tiny", numerics={"registration": [0.3, 0.0]}))
    shifted_xy = preset("tiny", numerics={"registration": [0.3, 0.1]})
    assert shifted_x.symmetry == "half"
    assert shifted_x.scene.model_axis == pytest.approx((0.3 * 0.5e-3, 0.0))
    # the registration moves the axis, not the lattice: the same points as the centred half model
    np.testing.assert_array_equal(shifted_x.points.x, build_model(tiny.scene, "half").points.x)
    from engine.scene import resolve_symmetry
    assert resolve_symmetry(shifted_xy) == "full"


def test_constants_reach_the_kernel(tiny):
    scene = tiny.scene
    c = tiny.constants
    K = scene.material.youngs_modulus / 1.5
    assert c.law == DUCTILE and c.bulk_modulus == pytest.approx(K, rel=1e-15)
    # c = 18 K / (pi delta^4) at the scene's horizon (Silling & Askari 2005), delta = 3.015 x 0.5 mm
    assert scene.horizon == pytest.approx(3.015 * 0.5e-3, rel=1e-12)
    assert c.micromodulus == pytest.approx(18 * K / (math.pi * scene.horizon**4), rel=1e-14)
    assert tiny.kernel_yield_stretch == c.yield_stretch == 0.006
    assert c.break_stretch == scene.ultimate_stretch == 0.03
    held = scene_constants(preset("tiny", material={"ultimate_stretch_horizon": 0.75375e-3}))
    # G held at the standard horizon: s_u = s_y/2 + (s_u - s_y/2) delta_ref / delta
    assert held.break_stretch == pytest.approx(0.003 + 0.027 * 0.75375e-3 / scene.horizon, rel=1e-12)


def test_a_brittle_bond_is_a_ductile_one_that_never_yields(tiny):
    scene = preset("tiny", material={"bond_law": "brittle"})
    model = dataclasses.replace(tiny, scene=scene, constants=scene_constants(scene))
    c, m = model.constants, scene.material
    assert c.law == BRITTLE and model.kernel_yield_stretch == NEVER_YIELDS
    K = m.youngs_modulus / 1.5
    # s0 = sqrt(5 G0 / (9 K delta)), G0 = K_Ic^2 / E (Silling & Askari 2005)
    s0 = math.sqrt(5 * m.fracture_toughness**2 / m.youngs_modulus / (9 * K * scene.horizon))
    assert c.break_stretch == pytest.approx(s0, rel=1e-14)


@pytest.mark.parametrize("precision,arith,weights,plastic", [
    ("float64", np.float64, np.float64, np.float64),
    ("mixed", np.float64, np.float32, np.float64),
    ("float32", np.float32, np.float32, np.float32),
])
def test_precision_sets_the_storage_types(tiny, precision, arith, weights, plastic):
    scene = tiny.scene.model_copy(update={"numerics": tiny.scene.numerics.model_copy(update={"precision": precision})})
    model = dataclasses.replace(tiny, scene=scene)
    assert (model.dtype, model.weight_dtype, model.plastic_dtype) == (arith, weights, plastic)


@pytest.mark.parametrize("nose,angle,code,tan", [("hemispherical", 90.0, 0, 1.0), ("conical", 60.0, 1, 3**-0.5),
                                                  ("blunt", 90.0, 2, 1.0)])
def test_nose_code_and_half_angle(tiny, nose, angle, code, tan):
    scene = preset("tiny", nose=nose, projectile={"cone_angle_deg": angle})
    model = dataclasses.replace(tiny, scene=scene)
    assert model.nose_code == code and model.tan_half_angle == pytest.approx(tan, rel=1e-14)


def test_the_remembered_stable_bound_follows_density_and_stiffness():
    """stable_dt_bound is remembered per discretisation and material: a changed density or modulus
    must give a new bound, by the closed form dt = sqrt(2 rho / sum c V / |xi|) (Silling & Askari
    2005): dt scales with sqrt(rho) and, c being proportional to E at fixed nu, with 1/sqrt(E)."""
    from engine.model import stable_dt_bound

    base = preset("tiny")
    b0 = stable_dt_bound(base)
    assert stable_dt_bound(preset("tiny")) == b0  # the same scene again: the same number
    light = stable_dt_bound(preset("tiny", material={"density": base.material.density / 4}))
    stiff = stable_dt_bound(preset("tiny", material={"youngs_modulus": 4 * base.material.youngs_modulus}))
    assert light == pytest.approx(0.5 * b0, rel=1e-12)  # round-off only
    assert stiff == pytest.approx(0.5 * b0, rel=1e-12)
    assert stable_dt_bound(preset("tiny", impact_velocity=40.0, nose="blunt")) == b0  # the projectile is not in it


def test_an_impact_too_slow_for_the_lattice_is_refused():
    # lowest_impact_velocity = dx / cap: tiny's 0.5 mm over its 1 ms cap is 0.5 m/s; the CLI, sweep
    # plans and HTTP intake all ask check_impact, so they refuse the same scenes with one message
    assert lowest_impact_velocity(preset("tiny")) == pytest.approx(0.5)
    with pytest.raises(SceneError, match=r"projectile\.impact_velocity \(0\.49 m/s\).*at least 0\.5 m/s"):
        check_impact(preset("tiny", impact_velocity=0.49))
    check_impact(preset("tiny", impact_velocity=0.5))
    with pytest.raises(SceneError, match=r"numerics\.max_time = 2e-06 s.*at least 250 m/s"):  # a short cap
        check_impact(preset("tiny", impact_velocity=150.0, numerics={"max_time": 2e-6}))


def test_the_slowest_impact_named_is_accepted_and_counts_the_normal_advance():
    # 0.5 mm over a 1.5 ms cap is 0.33333 m/s: the message once said "at least 0.3333 m/s", which it
    # then refused; the floor is rounded up to the digits printed
    short = {"max_time": 1.5e-3}
    low = lowest_impact_velocity(preset("tiny", numerics=short))
    assert low == 0.3334 and low >= 0.5e-3 / 1.5e-3
    with pytest.raises(SceneError, match=r"at least 0\.3334 m/s"):
        check_impact(preset("tiny", impact_velocity=0.3333, numerics=short))
    check_impact(preset("tiny", impact_velocity=0.3334, numerics=short))
    # an oblique flight advances v cos(theta) towards the sheet: at 60 degrees twice the speed is needed
    tilt = lowest_impact_velocity(preset("tiny", projectile={"obliquity_deg": 60.0}, plate={"span_diameter": 0.06}))
    assert tilt == pytest.approx(2 * lowest_impact_velocity(preset("tiny")), rel=1e-3)
