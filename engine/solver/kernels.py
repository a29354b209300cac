"""Time-loop kernels: plain Numba functions over arrays, no allocation inside the loop.

State layout (n dense lattice nodes; slots = stencil bonds, see lattice.Bonds):
  u, v    : (3, n) float64 displacement m, velocity m/s (structure of arrays)
  uc      : (3, n) the displacement in the arithmetic precision T (u itself when T is float64)
  a       : (3, n) acceleration m/s^2, in T
  w, sp   : (slots,) bond weight (0 = no bond or broken) and plastic stretch, each stored in T or
            narrower (precision "mixed": float32 weights under float64 arithmetic)
  e_plastic, e_broken : (rows,) float64 energy dissipated in plastic flow / lost with broken bonds, J
  proj    : (PROJ_SIZE,) projectile state, indexed by the P_* constants below
Each pair is stored once (half stencil). Energies are per model (a quarter model books a
quarter of the plate).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types
from numba.extending import overload

from ..discretization.lattice import GHOST, RUN_DEAD, RUN_YIELDED
from ..physics.bond_law import ductile
from ..physics.nose import nearest_surface

# Projectile state (one float64 array the kernels update in place):
P_Z = 0          # tip height, m (back face of the sheet at 0)
P_VZ = 1         # axial velocity, m/s (the flight direction is -z: negative while it flies in)
P_IMPULSE = 2    # accumulated axial contact impulse on the projectile (model share), N s
P_LOSS = 3       # contact dissipation (model share), J
P_T_FIRST = 4    # time of the first step with an axial contact impulse, s (-1: none yet)
P_T_LAST = 5     # time of the last such step, s (-1: none yet)
P_AXIS_X = 6     # impact point: axis offset from the plate centre, m
P_AXIS_Y = 7
P_TIME = 8       # simulated time, s
PROJ_SIZE = 9
# an axial impulse below this fraction of (model mass x 1 m/s) in one step is rounding (a point
# relocated onto the side of the shank moves radially only), not contact
CONTACT_IMPULSE_EPS = 1e-12

_OPTS = dict(cache=True, error_model="numpy")
# Reassociation lets LLVM vectorise the energy sums of the stencil loop; results stay
# deterministic for a given build and thread count (the summation order is fixed).
_VEC = dict(_OPTS, fastmath={"reassoc", "nsz"})


def bond_stretch(rx, ry, rz, ex, ey, ez, xk, yk, zk, L, iL):
    """(stretch s = |y|/|xi| - 1, 1/|y|) of a bond of deformed vector y = (rx, ry, rz) = xi + eta
    (Silling & Askari 2005), in the precision of its arguments; compiled through the overload below."""
    raise NotImplementedError("only callable from compiled kernels")


@overload(bond_stretch, inline="always")
def _bond_stretch(rx, ry, rz, ex, ey, ez, xk, yk, zk, L, iL):
    if isinstance(rx, types.Float) and rx.bitwidth == 32:
        one, tiny = np.float32(1.0), np.float32(1e-30)

        def single(rx, ry, rz, ex, ey, ez, xk, yk, zk, L, iL):
            # |xi+eta|^2 - |xi|^2 = (2 xi + eta).eta: no cancellation, which single precision needs
            num = (xk + rx) * ex + (yk + ry) * ey + (zk + rz) * ez
            d = math.sqrt(L * L + num) + tiny  # the floor leaves any real length unchanged
            inv = one / (d * (d + L))  # 1/d = inv (d + L), 1/(d + L) = inv d
            return num * inv * d * iL, inv * (d + L)
        return single

    def double(rx, ry, rz, ex, ey, ez, xk, yk, zk, L, iL):
        # |y|/|xi| - 1 directly: the cancellation costs ~1e-16 of stretch in float64, and this
        # form needs one square root, one division and no correction terms
        d = math.sqrt(rx * rx + ry * ry + rz * rz)
        # the floor leaves any real length unchanged (far below its last bit) and keeps f finite at
        # d = 0; an add, not a select, so the nested inline has no phi node
        return d * iL - 1.0, 1.0 / (d + 1e-30)
    return double


@njit(inline="always", **_OPTS)
def _row(r, row_node, row_len, row_layer, layer_start, kind):
    """First node, length, offset range of row r, and its energy share: a pair with a mirror
    ghost is shared with the mirrored quarter, so it books half."""
    lay = row_layer[r]
    i0 = row_node[r]
    return i0, row_len[r], layer_start[lay], layer_start[lay + 1], 0.5 if kind[i0] == GHOST else 1.0


@njit(inline="always", **_OPTS)
def _block_slot(row_base, block_start, n_slots, blk):
    """First stencil slot of block blk (rows are stored block by block)."""
    r = block_start[blk]
    return row_base[r] if r < row_base.shape[0] else n_slots


@njit(inline="always", **_OPTS)
def _part(row_base, block_start, n_slots, b0, b1, p, parts):
    """First block of part p when blocks [b0, b1) are split into `parts` contiguous runs of about
    equal slot count (a block goes to the part holding its midpoint): equal counts of blocks would
    leave one thread 1.3x the other's work on a quarter plate, whose blocks shrink towards the rim."""
    if p <= 0:
        return b0
    if p >= parts:
        return b1
    s0 = _block_slot(row_base, block_start, n_slots, b0)
    target = s0 + (_block_slot(row_base, block_start, n_slots, b1) - s0) * p / parts
    blk = b0
    while blk < b1 and 0.5 * (_block_slot(row_base, block_start, n_slots, blk)
                              + _block_slot(row_base, block_start, n_slots, blk + 1)) < target:
        blk += 1
    return blk


@njit(**_OPTS)
def fill_ghosts(u, dst, src, flip):
    """Mirror ghosts take their partner's displacement with u_x / u_y negated across the plane."""
    for g in range(dst.shape[0]):
        u[0, dst[g]] = flip[g, 0] * u[0, src[g]]
        u[1, dst[g]] = flip[g, 1] * u[1, src[g]]
        u[2, dst[g]] = u[2, src[g]]


@njit(inline="always", **_VEC)
def _pair_stretch(ux, uy, uz, i, j, xk, yk, zk, L, iL):
    """Deformed bond vector y = xi + u_j - u_i of nodes i, j across offset (xk, yk, zk) of length L,
    its stretch and 1/|y|: (rx, ry, rz, s, 1/|y|). One definition for force, settle and energy
    passes, so that they agree to rounding."""
    ex = ux[j] - ux[i]
    ey = uy[j] - uy[i]
    ez = uz[j] - uz[i]
    rx = xk + ex
    ry = yk + ey
    rz = zk + ez
    s, inv_d = bond_stretch(rx, ry, rz, ex, ey, ez, xk, yk, zk, L, iL)
    return rx, ry, rz, s, inv_d


@njit(inline="always", **_VEC)
def _pair_run(n, i0, j0, b0, ux, uy, uz, ax, ay, az, kind, w, sp, xk, yk, zk, L, iL, sy, sb, irho, mirror, plastic):
    """The pairs of one row with one offset: forces to both ends, bond law, breaking. Returns
    (sum of w |d sp|, sum of the broken pairs' w s_e^2, pairs that yielded (lean path: or broke),
    intact pairs left (lean path: n, not counted)), a pair with a mirror ghost counted half.
    `mirror` and `plastic` are literals at each call. mirror=False (no ghost partner in the run)
    drops the ghost test. plastic=False (no pair of the run has yielded
    yet, so sp = 0) is the lean path most runs take: sp is neither read nor written, nothing is
    stored and no energy is summed; when a pair yields or breaks, the caller books it with _settle.
    Nodes i0 + t pair with j0 + t in slot b0 + t (unsigned: Numba adds no negative-index test, and
    no view is made per run: each view costs a call and an atomic update of its array's reference
    count, which both threads share; dropping the 9 views per run made the whole step 0.80x)."""
    T = type(L)
    zero = T(0.0)
    one = T(1.0)
    epk = zero
    ebk = zero
    n_event = 0
    n_intact = 0
    for t in range(n):
        i = i0 + np.uint64(t)
        j = j0 + np.uint64(t)
        b = b0 + np.uint64(t)
        rx, ry, rz, s, inv_d = _pair_stretch(ux, uy, uz, i, j, xk, yk, zk, L, iL)
        wb = T(w[b])
        se, d_sp, broken = ductile(s, T(sp[b]) if plastic else zero, sy, sb)
        wn = zero if broken else wb  # a weight of 0 (no bond, broken) adds nothing
        if plastic or mirror:
            sh = (T(0.5) if kind[j] == GHOST else one) if mirror else one
            ebk += sh * (wb - wn) * se * se
            epk += sh * wn * abs(d_sp)
            if broken:
                w[b] = zero
            if d_sp != zero:
                sp[b] = s - se
            n_event += 1 if d_sp != zero else 0
            n_intact += 1 if wn != zero else 0
        else:
            n_event += 1 if (d_sp != zero) | broken else 0
        f = wn * se * irho * inv_d
        fx = f * rx
        fy = f * ry
        fz = f * rz
        ax[i] += fx
        ay[i] += fy
        az[i] += fz
        ax[j] -= fx
        ay[j] -= fy
        az[j] -= fz
    return epk, ebk, n_event, (n_intact if plastic or mirror else n)


@njit(inline="always", **_VEC)
def _settle(n, i0, j0, b0, ux, uy, uz, w, sp, xk, yk, zk, L, iL, sy, sb):
    """Books the pairs of a lean (elastic, ghost-free) run that yielded or broke in this step: the
    same stretch and law as _pair_run with sp = 0; stores their plastic stretch and zero weight and
    returns (sum of w |d sp|, sum of the broken pairs' w s_e^2, pairs that yielded, intact pairs
    left). Rare: a run passes here in the step its first pair yields (or, for a brittle law, a pair
    breaks)."""
    zero = type(L)(0.0)
    epk = zero
    ebk = zero
    n_yield = 0
    n_intact = 0
    for t in range(n):
        i = i0 + np.uint64(t)
        j = j0 + np.uint64(t)
        b = b0 + np.uint64(t)
        _, _, _, s, _ = _pair_stretch(ux, uy, uz, i, j, xk, yk, zk, L, iL)
        wb = type(L)(w[b])
        se, d_sp, broken = ductile(s, zero, sy, sb)
        wn = zero if broken else wb
        ebk += (wb - wn) * se * se
        epk += wn * abs(d_sp)
        if broken:
            w[b] = zero
        if d_sp != zero:
            sp[b] = s - se
            n_yield += 1
        n_intact += 1 if wn != zero else 0
    return epk, ebk, n_yield, n_intact


@njit(parallel=True, **_VEC)
def forces(row_node, row_base, row_len, row_layer, layer_k, layer_start, lin_off, xi, length, inv_length,
           block_start, color_start, parts, kind, ghosts_before, w, sp, runs, u, s_y, s_break, inv_rho, vol,
           a, e_plastic, e_broken):
    """Bond forces, bond-law update and breaking, each pair once (half stencil): the pair force
    f = c s_e (y_j - y_i)/|y_j - y_i| (Silling & Askari 2005) goes to i and, opposite, to j.
    Blocks of one colour run in parallel and never share a node, split into `parts` (the thread
    count) runs of equal work; the result does not depend on the split. Generic in the arithmetic
    precision T = u.dtype: xi, length, inv_length (1/|xi| per offset, 1/m) and a are of type T
    too; w and sp may be stored narrower (read widened to T).
    Adds to a, which kick_drift zeroes. ghosts_before: (n+1,) mirror ghosts among nodes [0, j).
    runs: (rows, max offsets per row) uint8 state of each run (row, q), lattice.run_states: a dead
    run is skipped (broken bonds cost nothing once the last of a run is gone), a yielded one reads
    its plastic stretch, an elastic one takes the lean path.
    e_plastic, e_broken: (rows,) float64, J.

    The inner loop (_pair_run) covers one run, a row with one offset, with no branch, so that LLVM
    vectorises it; it has one division and one square root, and reads the row's pair block front
    to back. It indexes the whole component rows with unsigned offsets rather than taking views."""
    T = u.dtype.type
    sy = T(s_y)
    sb = T(s_break)
    irho = T(inv_rho)
    ux, uy, uz = u[0], u[1], u[2]
    ax, ay, az = a[0], a[1], a[2]
    for color in range(2):
        c0, c1 = color_start[color], color_start[color + 1]
        for p in prange(parts):  # one run of blocks per thread, balanced by slot count
            for blk in range(_part(row_base, block_start, w.shape[0], c0, c1, p, parts),
                             _part(row_base, block_start, w.shape[0], c0, c1, p + 1, parts)):
                for r in range(block_start[blk], block_start[blk + 1]):
                    i0, n, q0, q1, row_share = _row(r, row_node, row_len, row_layer, layer_start, kind)
                    ep = 0.0
                    eb = 0.0
                    iu = np.uint64(i0)
                    for q in range(q0, q1):
                        k = layer_k[q]
                        j0 = i0 + lin_off[k]
                        ju = np.uint64(j0)
                        bu = np.uint64(row_base[r] + (q - q0) * n)
                        xk, yk, zk, L = xi[0, k], xi[1, k], xi[2, k], length[k]
                        iL = inv_length[k]  # loaded, not 1/L: LLVM would turn x * (1/L) into a second division
                        state = runs[r, q - q0]
                        if state == RUN_DEAD:  # every bond of the run broken (or none from the start)
                            continue
                        if ghosts_before[j0 + n] > ghosts_before[j0]:
                            epk, ebk, n_yield, n_intact = _pair_run(n, iu, ju, bu, ux, uy, uz, ax, ay, az, kind, w, sp,
                                                                    xk, yk, zk, L, iL, sy, sb, irho, True, True)
                        elif state == RUN_YIELDED:
                            epk, ebk, n_yield, n_intact = _pair_run(n, iu, ju, bu, ux, uy, uz, ax, ay, az, kind, w, sp,
                                                                    xk, yk, zk, L, iL, sy, sb, irho, False, True)
                        else:  # most runs: no ghost partner and elastic so far
                            epk, ebk, n_event, n_intact = _pair_run(n, iu, ju, bu, ux, uy, uz, ax, ay, az, kind, w, sp,
                                                                    xk, yk, zk, L, iL, sy, sb, irho, False, False)
                            n_yield = 0
                            if n_event > 0:
                                epk, ebk, n_yield, n_intact = _settle(n, iu, ju, bu, ux, uy, uz, w, sp, xk, yk, zk, L,
                                                                      iL, sy, sb)
                        if n_intact == 0:
                            runs[r, q - q0] = RUN_DEAD
                        elif n_yield > 0:
                            runs[r, q - q0] = RUN_YIELDED
                        ep += float(epk) * float(L)
                        eb += float(ebk) * float(L)
                    # plastic work c s_y |d sp| |xi| V_i V_j and stored energy 1/2 c s_e^2 |xi| V_i V_j of the pairs
                    e_plastic[r] += row_share * s_y * ep * vol
                    e_broken[r] += row_share * 0.5 * eb * vol


@njit(parallel=True, **_VEC)
def elastic_energy(row_node, row_base, row_len, row_layer, layer_k, layer_start, lin_off, xi, length, inv_length,
                   block_start, color_start, parts, kind, ghosts_before, w, sp, runs, u, vol, out):
    """Elastic energy per node, J (out: (n,)): half of each intact pair's 1/2 c s_e^2 |xi| V_i V_j
    to each end, a pair with a mirror ghost counted half (it is shared with the mirrored quarter).
    Indexed like forces (whole rows, unsigned offsets); dead runs hold no energy and are skipped."""
    for i in prange(out.shape[0]):
        out[i] = 0.0
    ux, uy, uz = u[0], u[1], u[2]
    for color in range(2):
        c0, c1 = color_start[color], color_start[color + 1]
        for p in prange(parts):
            for blk in range(_part(row_base, block_start, w.shape[0], c0, c1, p, parts),
                             _part(row_base, block_start, w.shape[0], c0, c1, p + 1, parts)):
                for r in range(block_start[blk], block_start[blk + 1]):
                    i0, n, q0, q1, row_share = _row(r, row_node, row_len, row_layer, layer_start, kind)
                    iu = np.uint64(i0)
                    for q in range(q0, q1):
                        if runs[r, q - q0] == RUN_DEAD:
                            continue
                        k = layer_k[q]
                        ju = np.uint64(i0 + lin_off[k])
                        bu = np.uint64(row_base[r] + (q - q0) * n)
                        xk, yk, zk = xi[0, k], xi[1, k], xi[2, k]
                        L = length[k]
                        iL = inv_length[k]
                        for t in range(n):
                            i = iu + np.uint64(t)
                            j = ju + np.uint64(t)
                            b = bu + np.uint64(t)
                            _, _, _, s, _ = _pair_stretch(ux, uy, uz, i, j, xk, yk, zk, L, iL)
                            se = s - sp[b]
                            sh = row_share * (0.5 if kind[j] == GHOST else 1.0)
                            e = 0.25 * sh * float(w[b] * se * se * L) * vol
                            out[i] += e
                            out[j] += e


@njit(**_OPTS)
def intact_bonds(row_node, row_base, row_len, row_layer, layer_start, lin_off, layer_k, w, out):
    """Intact bonds per node, both ends of every pair counted (out: (n,))."""
    out[:] = 0
    for r in range(row_node.shape[0]):
        i0 = row_node[r]
        n = row_len[r]
        q0 = layer_start[row_layer[r]]
        for q in range(q0, layer_start[row_layer[r] + 1]):
            j0 = i0 + lin_off[layer_k[q]]
            b0 = row_base[r] + (q - q0) * n
            for t in range(n):
                if w[b0 + t] != 0.0:
                    out[i0 + t] += 1
                    out[j0 + t] += 1


@njit(parallel=True, **_OPTS)
def kick_drift(movable, u, uc, v, a, dt, kick_fraction):
    """v += kick_fraction dt a, then u += dt v (and its copy uc in the arithmetic precision), and a
    is zeroed for the next force pass (fused here: one pass over a less): kick_fraction 1/2 for
    the first step of a chunk, 1 where the closing half kick of the previous step is fused with
    this one (leapfrog). Fixed nodes have v = 0, so a select instead of a branch keeps them."""
    h = kick_fraction * dt
    for i in prange(u.shape[1]):
        hi = h if movable[i] else 0.0
        for d in range(3):
            vd = v[d, i] + hi * a[d, i]
            v[d, i] = vd
            ud = u[d, i] + dt * vd
            u[d, i] = ud
            uc[d, i] = ud
            a[d, i] = 0.0


@njit(parallel=True, **_OPTS)
def kick(movable, v, a, dt):
    for i in prange(v.shape[1]):
        if movable[i]:
            for d in range(3):
                v[d, i] += 0.5 * dt * a[d, i]


@njit(**_OPTS)
def contact(x, u, uc, v, a_cand, candidates, mass_point, proj, model_mass, nose, radius, tan_half, edge, dt,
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
    difference of the moved points instead books the bond work as a loss. a_cand: (3, candidates)
    the candidates' accelerations a^n (a itself is zeroed by then). Positions relative to the
    axis (proj[P_AXIS_X], proj[P_AXIS_Y]). A step with an axial impulse above CONTACT_IMPULSE_EPS
    sets the first and last contact times. Returns the number of points moved.
    """
    zt = proj[P_Z]
    ax = proj[P_AXIS_X]
    ay = proj[P_AXIS_Y]
    p = 0.0
    n_in = 0
    r2max = radius * radius
    for c in range(candidates.shape[0]):
        i = candidates[c]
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
    for m in range(n_in):
        c = c_index[m]
        i = candidates[c]
        for k in range(3):
            jk = c_impulse[k, m]
            # v^n = v_half - dt/2 a^n, with v_half the drift velocity before the impulse
            vn = v[k, i] - jk / mass_point - 0.5 * dt * a_cand[k, c]
            d -= jk * (vn + 0.5 * jk / mass_point)
    proj[P_LOSS] += d
    return n_in


@njit(nogil=True, **_OPTS)  # releases the GIL: a worker's heartbeat thread runs during a chunk
def run_steps(n_steps, dt, x, u, uc, v, a, movable, candidates, ghost_dst, ghost_src, ghost_flip,
              row_node, row_base, row_len, row_layer, layer_k, layer_start, lin_off, xi, length, inv_length,
              block_start, color_start, parts, kind, ghosts_before, w, sp, runs,
              s_y, s_break, rho, vol, e_plastic, e_broken, proj, model_mass,
              nose, radius, tan_half, edge, c_index, c_impulse, a_cand):
    """Velocity Verlet with relocation contact for n_steps (inner half kicks fused); returns the
    points in contact at the last step. a_cand: (3, >= candidates) scratch."""
    inv_rho = 1.0 / rho
    mass_point = rho * vol
    n_in = 0
    for step in range(n_steps):
        for c in range(candidates.shape[0]):  # contact needs a^n, which kick_drift zeroes
            for k in range(3):
                a_cand[k, c] = a[k, candidates[c]]
        kick_drift(movable, u, uc, v, a, dt, 0.5 if step == 0 else 1.0)
        proj[P_Z] += dt * proj[P_VZ]
        proj[P_TIME] += dt
        n_in = contact(x, u, uc, v, a_cand, candidates, mass_point, proj, model_mass,
                       nose, radius, tan_half, edge, dt, c_index, c_impulse)
        fill_ghosts(uc, ghost_dst, ghost_src, ghost_flip)
        forces(row_node, row_base, row_len, row_layer, layer_k, layer_start, lin_off, xi, length, inv_length,
               block_start, color_start, parts, kind, ghosts_before, w, sp, runs, uc, s_y, s_break, inv_rho,
               vol, a, e_plastic, e_broken)
    kick(movable, v, a, dt)  # closing half kick: full-step velocities for the ledger
    return n_in


@njit(parallel=True, **_OPTS)
def stable_dt_per_point(start, koff, length, weight, rho, out):
    """dt_i = sqrt(2 rho / sum_j V_j c_ij / |xi_ij|) (Silling & Askari 2005); weight holds c V_j."""
    for i in prange(start.shape[0] - 1):
        s = 0.0
        for b in range(start[i], start[i + 1]):
            s += weight[b] / length[koff[b]]
        out[i] = math.sqrt(2.0 * rho / s) if s > 0.0 else np.inf
