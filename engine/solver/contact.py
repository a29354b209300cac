"""Contact between the rigid projectile and the sheet: which points it can reach in a chunk of
steps (candidates, NumPy, once per chunk) and the relocation step (a Numba kernel, every step).
The nose shapes and their nearest surface point are physics (physics.nose)."""
from __future__ import annotations

import numpy as np
from numba import njit

from ..discretization.lattice import FREE
from ..physics.nose import nearest_surface
from .state import (
    P_AXIS_X,
    P_AXIS_Y,
    P_IMPULSE,
    P_IMPULSE_X,
    P_IMPULSE_Y,
    P_LOSS,
    P_T_FIRST,
    P_T_LAST,
    P_TIME,
    P_VX,
    P_VY,
    P_VZ,
    P_Z,
)

# an axial impulse below this fraction of (model mass x 1 m/s) in one step is rounding (a point
# relocated onto the side of the shank moves radially only), not contact
CONTACT_IMPULSE_EPS = 1e-12


def axis_r2(y: np.ndarray, state: np.ndarray) -> np.ndarray:
    """Squared distance of positions y (3, n) from the projectile's axis, m^2 (state: Body.state)."""
    return (y[0] - state[P_AXIS_X]) ** 2 + (y[1] - state[P_AXIS_Y]) ** 2


def candidates(x: np.ndarray, u: np.ndarray, kind: np.ndarray, dx: float, state: np.ndarray, radius: float,
               horizon_time: float, vmax: float) -> np.ndarray:
    """Free points at positions x + u ((3, n) each, m) the projectile (Body.state, radius m) can
    reach within horizon_time (s), given the fastest point's speed vmax (m/s): contact work only
    near it. Compiled (_near): on a small plate this search is run once per chunk of a few steps."""
    reach = 2.0 * dx + (vmax + abs(state[P_VZ])) * horizon_time * 1.5
    lateral = float(np.hypot(state[P_VX], state[P_VY]))
    r = radius + reach
    if lateral != 0.0:  # an oblique impact: the axis moves too (the normal impact's test is unchanged)
        r += lateral * horizon_time * 1.5
    out = np.empty(kind.shape[0], np.int64)
    return out[:_near(x, u, kind, state[P_AXIS_X], state[P_AXIS_Y], r ** 2, state[P_Z] - reach, out)]


@njit(cache=True)
def _near(x, u, kind, ax, ay, r2_max, z_min, out):
    """Writes to out the free points with (x - ax)^2 + (y - ay)^2 < r2_max and z > z_min (current
    positions x + u, m); returns their count. The same operations as axis_r2, point by point."""
    count = 0
    for i in range(kind.shape[0]):
        if kind[i] != FREE:
            continue
        dxa = (x[0, i] + u[0, i]) - ax
        dya = (x[1, i] + u[1, i]) - ay
        if dxa ** 2 + dya ** 2 < r2_max and x[2, i] + u[2, i] > z_min:
            out[count] = i
            count += 1
    return count


@njit(cache=True, error_model="numpy")
def contact(field, scratch, body, mass_point, dt):
    """Relocation contact (the paper's eqs. 3-4, after Silling & Askari 2005): a point found inside
    the projectile moves to the nearest surface point, its velocity becomes (y_new - y_old)/dt, and
    the projectile takes the opposite momentum, so momentum is conserved exactly: the axial part
    always, the lateral parts in the components the projectile is free in (body.lateral: an oblique
    impact; a normal impact flies along z as if guided, the lateral impulses go to the guide).
    field: Field, scratch: Scratch (its a_cand holds the candidates' accelerations a^n; field.a
    is zeroed by then), body: Body; mass_point: mass of one point, kg.

    Energy (from the velocity Verlet identity, trapezoidal bond work; docs/model.md): the impulse
    J_i acts between the half kicks and also moves point i by J_i dt/m, so the plate gains
    J_i . (v_i^n + J_i/(2m)) over the step (v^n the full-step velocity before it) while the
    projectile gives J . V_bar, V_bar = (V^n + V^(n+1))/2 over its free components (J_z V_bar_z
    for a normal impact). The contact dissipates the difference,
    D = sum_i J_i . (V_bar - v_i^n - J_i/(2m)): ~0 for a point riding on the nose, 1/2 m V^2
    for a point at rest picked up in one step (a plastic collision). A plain kinetic-energy
    difference of the moved points instead books the bond work as a loss. Positions are taken
    relative to the axis. A step with an axial impulse above CONTACT_IMPULSE_EPS sets the first
    and last contact times. Returns the number of points moved.
    """
    x, u, uc, v = field.x, field.u, field.uc, field.v
    cand, c_index, c_impulse, a_cand = scratch.candidates, scratch.index, scratch.impulse, scratch.a_cand
    proj, model_mass = body.state, body.mass
    nose, radius, tan_half, edge = body.nose, body.radius, body.tan_half, body.edge
    zt = proj[P_Z]
    ax = proj[P_AXIS_X]
    ay = proj[P_AXIS_Y]
    p = 0.0
    px = 0.0  # the lateral momentum given to the points, summed apart so that p's arithmetic is unchanged
    py = 0.0
    n_in = 0
    r2max = radius * radius
    for c in range(cand.shape[0]):
        i = cand[c]
        yz = x[2, i] + u[2, i]
        h = yz - zt
        if h <= 0.0:
            continue
        yx = x[0, i] + u[0, i] - ax
        yy = x[1, i] + u[1, i] - ay
        if yx * yx + yy * yy >= r2max:
            continue
        inside, xs, ys, hs = nearest_surface(nose, radius, tan_half, edge, yx, yy, h)
        if not inside:
            continue
        dv0 = (xs - yx) / dt
        dv1 = (ys - yy) / dt
        dv2 = (zt + hs - yz) / dt
        c_index[n_in] = c
        c_impulse[0, n_in] = mass_point * dv0
        c_impulse[1, n_in] = mass_point * dv1
        c_impulse[2, n_in] = mass_point * dv2
        n_in += 1
        p += mass_point * dv2
        px += mass_point * dv0
        py += mass_point * dv1
        u[0, i] = xs + ax - x[0, i]
        u[1, i] = ys + ay - x[1, i]
        u[2, i] = zt + hs - x[2, i]
        for k in range(3):
            uc[k, i] = u[k, i]
        v[0, i] += dv0
        v[1, i] += dv1
        v[2, i] += dv2
    if abs(p) > CONTACT_IMPULSE_EPS * model_mass:
        if proj[P_T_FIRST] < 0.0:
            proj[P_T_FIRST] = proj[P_TIME]
        proj[P_T_LAST] = proj[P_TIME]
    vp = proj[P_VZ]
    vp_new = vp - p / model_mass
    proj[P_VZ] = vp_new
    proj[P_IMPULSE] -= p
    d = p * 0.5 * (vp + vp_new)  # sum J_z V_bar
    lateral = body.lateral
    if lateral > 0:  # the same momentum exchange and J . V_bar term in x (and y: full model)
        vx = proj[P_VX]
        vx_new = vx - px / model_mass
        proj[P_VX] = vx_new
        proj[P_IMPULSE_X] -= px
        d += px * 0.5 * (vx + vx_new)  # sum J_x V_bar_x
        if lateral > 1:
            vy = proj[P_VY]
            vy_new = vy - py / model_mass
            proj[P_VY] = vy_new
            proj[P_IMPULSE_Y] -= py
            d += py * 0.5 * (vy + vy_new)  # sum J_y V_bar_y
    for m in range(n_in):
        c = c_index[m]
        i = cand[c]
        for k in range(3):
            jk = c_impulse[k, m]
            # v^n = v_half - dt/2 a^n, with v_half the drift velocity before the impulse
            vn = v[k, i] - jk / mass_point - 0.5 * dt * a_cand[k, c]
            d -= jk * (vn + 0.5 * jk / mass_point)
    proj[P_LOSS] += d
    return n_in
