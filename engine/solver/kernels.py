"""Time-loop kernels: plain Numba functions over arrays, no allocation inside the loop.

State layout (n points, nb directed bonds):
  u, v, a : (n, 3) displacement m, velocity m/s, acceleration m/s^2
  sp, w   : (nb,) plastic stretch, current bond weight (0 once broken), see lattice.Bonds
  e_plastic, e_broken : (n,) energy dissipated in plastic flow / lost with broken bonds, J
  proj    : (4,) projectile tip height z m, axial velocity m/s, accumulated axial contact impulse
            on the projectile N s, contact dissipation J
Energies are per model (a quarter model books a quarter of the plate).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..physics.bond_law import brittle, ductile
from ..physics.constants import DUCTILE
from ..physics.nose import nearest_surface

_OPTS = dict(cache=True, error_model="numpy")


@njit(inline="always", **_OPTS)
def _bond_vector(b, i, u, nbr, koff, mirror, xi):
    j = nbr[b]
    k = koff[b]
    ujx = u[j, 0]
    ujy = u[j, 1]
    if mirror[b] & 1:
        ujx = -ujx
    if mirror[b] & 2:
        ujy = -ujy
    rx = xi[k, 0] + ujx - u[i, 0]
    ry = xi[k, 1] + ujy - u[i, 1]
    rz = xi[k, 2] + u[j, 2] - u[i, 2]
    return j, k, rx, ry, rz


@njit(parallel=True, **_OPTS)
def forces(start, nbr, koff, mirror, xi, length, fixed, w, sp, u, law, s_y, s_break, inv_rho, vol,
           a, e_plastic, e_broken):
    """Bond forces, bond-law update and breaking; a_i = sum_j w_ij s_e (y_j - y_i)/|y_j - y_i| / rho
    (pairwise force f = c s e, Silling & Askari 2005). Each point books its share of the energy of
    its bonds: half for a bond to a free point, all of it for a bond to a fixed point."""
    for i in prange(start.shape[0] - 1):
        ax = 0.0
        ay = 0.0
        az = 0.0
        ep = 0.0
        eb = 0.0
        for b in range(start[i], start[i + 1]):
            wb = w[b]
            if wb == 0.0:
                continue
            j, k, rx, ry, rz = _bond_vector(b, i, u, nbr, koff, mirror, xi)
            d = math.sqrt(rx * rx + ry * ry + rz * rz)
            L = length[k]
            s = (d - L) / L
            spb = sp[b]
            if law == DUCTILE:
                se, spn, broken = ductile(s, spb, s_y, s_break)
            else:
                se, spn, broken = brittle(s, spb, s_break, 0.0)
            if broken:
                share = 1.0 if fixed[j] else 0.5
                eb += share * 0.5 * wb * se * se * L  # stored energy 1/2 c s_e^2 |xi| V_i V_j
                w[b] = 0.0
                continue
            if spn != spb:
                share = 1.0 if fixed[j] else 0.5
                ep += share * wb * s_y * abs(spn - spb) * L  # plastic work c s_y |d sp| |xi| V_i V_j
                sp[b] = spn
            f = wb * se / d
            ax += f * rx
            ay += f * ry
            az += f * rz
        a[i, 0] = ax * inv_rho
        a[i, 1] = ay * inv_rho
        a[i, 2] = az * inv_rho
        e_plastic[i] += ep * vol
        e_broken[i] += eb * vol


@njit(parallel=True, **_OPTS)
def elastic_energy(start, nbr, koff, mirror, xi, length, fixed, w, sp, u, vol, out):
    """Elastic energy held by each point's share of its intact bonds, J."""
    for i in prange(start.shape[0] - 1):
        e = 0.0
        for b in range(start[i], start[i + 1]):
            wb = w[b]
            if wb == 0.0:
                continue
            j, k, rx, ry, rz = _bond_vector(b, i, u, nbr, koff, mirror, xi)
            L = length[k]
            se = (math.sqrt(rx * rx + ry * ry + rz * rz) - L) / L - sp[b]
            e += (1.0 if fixed[j] else 0.5) * 0.5 * wb * se * se * L
        out[i] = e * vol


@njit(parallel=True, **_OPTS)
def intact_bonds(start, w, out):
    for i in prange(start.shape[0] - 1):
        c = 0
        for b in range(start[i], start[i + 1]):
            if w[b] != 0.0:
                c += 1
        out[i] = c


@njit(parallel=True, **_OPTS)
def kick_drift(fixed, u, v, a, dt):
    for i in prange(u.shape[0]):
        if fixed[i]:
            continue
        for d in range(3):
            v[i, d] += 0.5 * dt * a[i, d]
            u[i, d] += dt * v[i, d]


@njit(parallel=True, **_OPTS)
def kick(fixed, v, a, dt):
    for i in prange(v.shape[0]):
        if fixed[i]:
            continue
        for d in range(3):
            v[i, d] += 0.5 * dt * a[i, d]


@njit(**_OPTS)
def contact(x, u, v, a, candidates, mass_point, proj, model_mass, nose, radius, tan_half, edge, dt,
            c_index, c_impulse):
    """Relocation contact (the paper's eqs. 3-4, after Silling & Askari 2005): a point found inside
    the projectile moves to the nearest surface point, its velocity becomes (y_new - y_old)/dt, and
    the projectile takes the opposite axial momentum, so momentum is conserved exactly.

    Energy (derived from the velocity Verlet identity, trapezoidal bond work): the impulse J_i acts
    between the half kicks and also moves point i by J_i dt/m, so the plate gains
    J_i . (v_i^n + J_i/(2m)) over the step (v^n the full-step velocity before it) while the
    projectile gives J_z (V^n + V^(n+1))/2. The contact dissipates the difference,
    D = sum_i J_i . (V_bar e_z - v_i^n - J_i/(2m)): ~0 for a point riding on the nose, 1/2 m V^2
    for a point at rest picked up in one step (a plastic collision). A plain kinetic-energy
    difference of the moved points instead books the bond work as a loss. Returns the number of
    points moved.
    """
    zt = proj[0]
    p = 0.0
    n_in = 0
    r2max = radius * radius
    for c in range(candidates.shape[0]):
        i = candidates[c]
        yz = x[i, 2] + u[i, 2]
        h = yz - zt
        if h <= 0.0:
            continue
        yx = x[i, 0] + u[i, 0]
        yy = x[i, 1] + u[i, 1]
        if yx * yx + yy * yy >= r2max:
            continue
        inside, xs, ys, hs = nearest_surface(nose, radius, tan_half, edge, yx, yy, h)
        if not inside:
            continue
        dv0 = (xs - yx) / dt
        dv1 = (ys - yy) / dt
        dv2 = (zt + hs - yz) / dt
        c_index[n_in] = i
        c_impulse[n_in, 0] = mass_point * dv0
        c_impulse[n_in, 1] = mass_point * dv1
        c_impulse[n_in, 2] = mass_point * dv2
        n_in += 1
        p += mass_point * dv2
        u[i, 0] = xs - x[i, 0]
        u[i, 1] = ys - x[i, 1]
        u[i, 2] = zt + hs - x[i, 2]
        v[i, 0] += dv0
        v[i, 1] += dv1
        v[i, 2] += dv2
    vp = proj[1]
    vp_new = vp - p / model_mass
    proj[1] = vp_new
    proj[2] -= p
    d = p * 0.5 * (vp + vp_new)  # sum J_z V_bar
    for c in range(n_in):
        i = c_index[c]
        for k in range(3):
            jk = c_impulse[c, k]
            # v^n = v_half - dt/2 a^n, with v_half the drift velocity before the impulse
            vn = v[i, k] - jk / mass_point - 0.5 * dt * a[i, k]
            d -= jk * (vn + 0.5 * jk / mass_point)
    proj[3] += d
    return n_in


@njit(**_OPTS)
def run_steps(n_steps, dt, x, u, v, a, fixed, candidates, start, nbr, koff, mirror, xi, length, w, sp,
              law, s_y, s_break, rho, vol, e_plastic, e_broken, proj, model_mass,
              nose, radius, tan_half, edge, c_index, c_impulse):
    """Velocity Verlet with relocation contact for n_steps; returns the points in contact at the
    last step."""
    inv_rho = 1.0 / rho
    mass_point = rho * vol
    n_in = 0
    for _ in range(n_steps):
        kick_drift(fixed, u, v, a, dt)
        proj[0] += dt * proj[1]
        n_in = contact(x, u, v, a, candidates, mass_point, proj, model_mass,
                       nose, radius, tan_half, edge, dt, c_index, c_impulse)
        forces(start, nbr, koff, mirror, xi, length, fixed, w, sp, u, law, s_y, s_break, inv_rho, vol,
               a, e_plastic, e_broken)
        kick(fixed, v, a, dt)
    return n_in


@njit(parallel=True, **_OPTS)
def stable_dt_per_point(start, koff, length, weight, rho, out):
    """dt_i = sqrt(2 rho / sum_j V_j c_ij / |xi_ij|) (Silling & Askari 2005); weight holds c V_j."""
    for i in prange(start.shape[0] - 1):
        s = 0.0
        for b in range(start[i], start[i + 1]):
            s += weight[b] / length[koff[b]]
        out[i] = math.sqrt(2.0 * rho / s) if s > 0.0 else np.inf
