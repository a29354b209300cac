"""Contact: nearest-surface relocation for each nose, and momentum exchange with the projectile."""
import math

import numpy as np
import pytest

from engine.physics.nose import BLUNT, CONICAL, HEMISPHERICAL, nearest_surface
from engine.solver import state as S
from engine.solver.contact import contact as contact_kernel
from engine.solver.state import Body, Field, Scratch

R = 0.0065
TAN45 = math.tan(math.radians(45))  # 90 degree cone


def touch(x, u, v, a, proj, nose, m_pt=1e-7, M=0.03, dt=1e-8):
    """One contact step of every point (x, u, v, a: (3, n)) against a projectile of state proj
    (R, TAN45, a sharp edge); returns the points moved."""
    n = x.shape[1]
    field = Field(x, u, u, v, np.zeros_like(v), np.ones(n, np.uint8))
    scratch = Scratch(np.arange(n, dtype=np.int64), np.zeros(n, np.int64), np.zeros((3, n)), a)
    return contact_kernel(field, scratch, Body(proj, M, nose, R, TAN45, 0.0), m_pt, dt)


def surface_samples(nose, edge=0.0, n=400):
    """Dense samples of the nose surface in the (r, h) half-plane, for a brute-force nearest point."""
    t = np.linspace(0, 1, n)
    if nose == HEMISPHERICAL:
        a = t * np.pi / 2
        curve = np.c_[R * np.sin(a), R - R * np.cos(a)]
        top = R
    elif nose == CONICAL:
        length = R / TAN45
        curve = np.c_[t * R, t * length]
        top = length
    else:
        face = np.c_[t * (R - edge), 0 * t]
        a = t * np.pi / 2
        arc = np.c_[R - edge + edge * np.sin(a), edge - edge * np.cos(a)]
        curve, top = np.r_[face, arc], edge
    side = np.c_[np.full(n, R), top + t * 0.01]
    return np.r_[curve, side]


CASES = [(HEMISPHERICAL, 0.0), (CONICAL, 0.0), (BLUNT, 0.0), (BLUNT, 0.002)]


@pytest.mark.parametrize("nose,edge", CASES, ids=["hemispherical", "conical", "blunt-sharp", "blunt-rounded"])
def test_points_inside_move_to_the_nearest_surface_point(nose, edge):
    rng = np.random.default_rng(7)
    samples = surface_samples(nose, edge)
    moved = 0
    for _ in range(300):
        x, y, h = rng.uniform(-R, R), rng.uniform(-R, R), rng.uniform(0, 1.2 * R)
        inside, xs, ys, hs = nearest_surface(nose, R, TAN45, edge, x, y, h)
        r = math.hypot(x, y)
        if not inside:
            continue
        moved += 1
        rs = math.hypot(xs, ys)
        # on the surface: distance to the sampled surface ~0 (sampling resolution R/400)
        assert np.min(np.hypot(samples[:, 0] - rs, samples[:, 1] - hs)) < 3 * R / 400
        # nearest: no sampled surface point is closer to the original point
        d = math.hypot(rs - r, hs - h)
        assert d <= np.min(np.hypot(samples[:, 0] - r, samples[:, 1] - h)) + 3 * R / 400
        # stays in the same meridian plane
        if r > 1e-9:
            assert xs * y == pytest.approx(ys * x, abs=1e-12)
        # a little further along the move it is outside
        if d > 1e-9:
            f = 1 + 1e-6 * R / d
            assert not nearest_surface(nose, R, TAN45, edge, x + f * (xs - x), y + f * (ys - y), h + f * (hs - h))[0]
    assert moved > 50


def test_points_outside_are_untouched():
    for nose in (HEMISPHERICAL, CONICAL, BLUNT):
        assert not nearest_surface(nose, R, TAN45, 0.0, 0.0, 0.0, -1e-6)[0]  # below the tip
        assert not nearest_surface(nose, R, TAN45, 0.0, 1.01 * R, 0.0, 0.01)[0]  # beside the shank
    assert not nearest_surface(CONICAL, R, TAN45, 0.0, 0.5 * R, 0.0, 0.4 * R)[0]  # outside the cone


def projectile(vz: float, axis=(0.0, 0.0)) -> np.ndarray:
    proj = np.zeros(S.PROJ_SIZE)
    proj[S.P_VZ] = vz
    proj[S.P_T_FIRST] = proj[S.P_T_LAST] = -1.0
    proj[S.P_AXIS_X], proj[S.P_AXIS_Y] = axis
    proj[S.P_TIME] = 5e-6
    return proj


def random_points(n: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    x = np.array([rng.uniform(-R, R, n), rng.uniform(-R, R, n), rng.uniform(-0.002, 0.004, n)])
    return x, rng.normal(scale=5.0, size=(3, n)), rng.normal(scale=1e6, size=(3, n))


@pytest.mark.parametrize("nose", [HEMISPHERICAL, CONICAL, BLUNT])
def test_contact_momentum_lost_by_projectile_is_gained_by_plate(nose):
    n, dt, m_pt, M = 200, 1e-8, 1e-7, 0.03
    x, v, a = random_points(n)
    u = np.zeros((3, n))
    proj = projectile(-150.0)
    p_plate0 = m_pt * v.sum(axis=1)
    p_proj0 = M * proj[S.P_VZ]
    n_in = touch(x, u, v, a, proj, nose, m_pt, M, dt)
    assert n_in > 10
    gain = m_pt * v.sum(axis=1)[2] - p_plate0[2]
    loss = p_proj0 - M * proj[S.P_VZ]
    assert gain != 0.0
    assert gain == pytest.approx(loss, rel=1e-12)  # axial momentum exchange is exact
    assert proj[S.P_IMPULSE] == pytest.approx(M * proj[S.P_VZ] - p_proj0, rel=1e-12)  # impulse on the projectile
    # the step's time is booked as the first and the last contact
    assert proj[S.P_T_FIRST] == proj[S.P_T_LAST] == 5e-6


@pytest.mark.parametrize("nose", [HEMISPHERICAL, CONICAL, BLUNT])
def test_contact_of_an_offset_axis_is_the_centred_contact_translated(nose):
    n, dt, m_pt, M = 200, 1e-8, 1e-7, 0.03
    x, v, a = random_points(n, seed=5)
    shift = np.array([[1.7e-4], [-0.9e-4], [0.0]])
    runs = []
    for xs, axis in ((x, (0.0, 0.0)), (x + shift, (shift[0, 0], shift[1, 0]))):
        u, vv, proj = np.zeros((3, n)), v.copy(), projectile(-150.0, axis)
        n_in = touch(xs, u, vv, a, proj, nose, m_pt, M, dt)
        runs.append((n_in, u, vv, proj))
    (n0, u0, v0, p0), (n1, u1, v1, p1) = runs
    assert n0 == n1 > 10
    # same points moved by the same amount (to rounding of the shifted coordinates, ~1e-19 m)
    np.testing.assert_allclose(u1, u0, atol=1e-15)
    np.testing.assert_allclose(v1, v0, atol=1e-15 / dt)
    assert p1[S.P_VZ] == pytest.approx(p0[S.P_VZ], rel=1e-12)


def test_a_step_without_contact_books_no_contact_time():
    n = 50
    x, v, a = random_points(n)
    x[2] = -0.01  # every point below the tip: nothing inside the projectile
    proj = projectile(-150.0)
    assert touch(x, np.zeros((3, n)), v, a, proj, HEMISPHERICAL) == 0
    assert proj[S.P_T_FIRST] == proj[S.P_T_LAST] == -1.0 and proj[S.P_VZ] == -150.0


def test_the_compiled_candidate_search_is_its_definition():
    """candidates (compiled, once per chunk) picks exactly the free points within radius + reach of
    the moving axis and above tip - reach, the definition written in NumPy here, on a state
    mid-impact (displaced points, an off-centre axis, clamped and ghost points present)."""
    from engine import preset
    from engine.discretization.lattice import FREE
    from engine.model import build_model
    from engine.solver.contact import axis_r2, candidates
    from engine.solver.stepper import Stepper

    m = build_model(preset("tiny", nose="hemispherical", impact_velocity=150.0))
    run = Stepper(m)
    run.advance(120)
    state = run.body.state.copy()
    state[S.P_AXIS_X] += 0.3 * m.points.dx  # off the mirror planes: no symmetry hides an error
    horizon_time, vmax = 6 * m.dt, run.max_speed()
    got = candidates(m.points.x, run.field.u, m.points.kind, m.points.dx, state, run.body.radius, horizon_time, vmax)
    y = m.points.x + run.field.u
    reach = 2.0 * m.points.dx + (vmax + abs(state[S.P_VZ])) * horizon_time * 1.5
    want = np.flatnonzero((axis_r2(y, state) < (run.body.radius + reach) ** 2) & (y[2] > state[S.P_Z] - reach)
                          & (m.points.kind == FREE))
    assert 0 < len(want) < np.count_nonzero(m.points.kind == FREE)  # a real subset, not all or none
    np.testing.assert_array_equal(got, want)
