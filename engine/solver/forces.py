"""Bond forces: the pair stretch, the bond law applied run by run, breaking, and the energies the
bonds hold or have dissipated. Plain Numba functions over the Stencil and BondState bundles
(solver.state), no allocation.

Each pair is stored once (half stencil). Energies are per model (a quarter model books a quarter
of the plate). The bond law and its sources: docs/model.md.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types
from numba.extending import overload

from ..discretization.lattice import GHOST, RUN_DEAD, RUN_YIELDED
from ..physics.bond_law import ductile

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
def block_slot(row_base, block_start, n_slots, blk):
    """First stencil slot of block blk (rows are stored block by block)."""
    r = block_start[blk]
    return row_base[r] if r < row_base.shape[0] else n_slots


@njit(inline="always", **_OPTS)
def part_start(row_base, block_start, n_slots, b0, b1, p, parts):
    """First block of part p when blocks [b0, b1) are split into `parts` contiguous runs of about
    equal slot count (a block goes to the part holding its midpoint): equal counts of blocks would
    leave the threads unequal work on a quarter plate, whose blocks shrink towards the rim."""
    if p <= 0:
        return b0
    if p >= parts:
        return b1
    s0 = block_slot(row_base, block_start, n_slots, b0)
    target = s0 + (block_slot(row_base, block_start, n_slots, b1) - s0) * p / parts
    blk = b0
    while blk < b1 and 0.5 * (block_slot(row_base, block_start, n_slots, blk)
                              + block_slot(row_base, block_start, n_slots, blk + 1)) < target:
        blk += 1
    return blk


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
def _pair_run(n, i0, j0, b0, ux, uy, uz, ax, ay, az, w, sp, xk, yk, zk, L, iL, sy, sb, irho, plastic):
    """The pairs of one row with one offset: their forces to both ends under the bond law, nothing
    stored and no energy summed. Returns how many intact pairs yield (or yield further) or break in
    this step: the caller books those with _settle, the same arithmetic again. `plastic` is a
    literal at each call: False for a run none of whose pairs has yielded (sp = 0, not read), True
    for a yielded run (sp read). A broken pair (w = 0) adds nothing and is no event: its plastic
    stretch is never read again.
    Nodes i0 + t pair with j0 + t in slot b0 + t (unsigned: Numba adds no negative-index test, and
    no view is made per run: each view costs a call and an atomic update of its array's reference
    count, which both threads share; docs/performance.md). No stores and no float sums, so the
    loop stays branch-free and LLVM vectorises it; most runs in most steps have no event."""
    T = type(L)
    zero = T(0.0)
    n_event = 0
    for t in range(n):
        i = i0 + np.uint64(t)
        j = j0 + np.uint64(t)
        b = b0 + np.uint64(t)
        rx, ry, rz, s, inv_d = _pair_stretch(ux, uy, uz, i, j, xk, yk, zk, L, iL)
        wb = T(w[b])
        se, d_sp, broken = ductile(s, T(sp[b]) if plastic else zero, sy, sb)
        wn = zero if broken else wb  # a weight of 0 (no bond, broken) adds nothing
        n_event += 1 if ((d_sp != zero) | broken) & (wb != zero) else 0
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
    return n_event


@njit(inline="always", **_VEC)
def _settle(n, i0, j0, b0, ux, uy, uz, kind, w, sp, xk, yk, zk, L, iL, sy, sb, mirror, plastic):
    """Books the pairs of a run with an event in this step (_pair_run): the same stretch and law
    (sp read where `plastic`); stores the new plastic stretches and the broken pairs' zero weight
    and returns (sum of w |d sp|, sum of the broken pairs' w s_e^2, pairs with a plastic increment,
    intact pairs left), a pair with a mirror ghost counted half (it is shared with the mirrored part
    of the plate). `mirror` (the run has a ghost partner) and `plastic` are literals."""
    T = type(L)
    zero = T(0.0)
    one = T(1.0)
    epk = zero
    ebk = zero
    n_yield = 0
    n_intact = 0
    for t in range(n):
        i = i0 + np.uint64(t)
        j = j0 + np.uint64(t)
        b = b0 + np.uint64(t)
        _, _, _, s, _ = _pair_stretch(ux, uy, uz, i, j, xk, yk, zk, L, iL)
        wb = T(w[b])
        se, d_sp, broken = ductile(s, T(sp[b]) if plastic else zero, sy, sb)
        wn = zero if broken else wb
        sh = (T(0.5) if kind[j] == GHOST else one) if mirror else one
        ebk += sh * (wb - wn) * se * se
        epk += sh * wn * abs(d_sp)
        if broken:
            w[b] = zero
        if d_sp != zero:
            sp[b] = s - se
            n_yield += 1
        n_intact += 1 if wn != zero else 0
    return epk, ebk, n_yield, n_intact


@njit(parallel=True, **_VEC)
def forces(st, bonds, law, u, a):
    """Bond forces, bond-law update and breaking, each pair once (half stencil): the pair force
    f = c s_e (y_j - y_i)/|y_j - y_i| (Silling & Askari 2005) goes to i and, opposite, to j.
    st: Stencil, bonds: BondState, law: BondLaw; u: (3, n) displacement and a: (3, n)
    acceleration, both in the arithmetic precision T = u.dtype (as are st.xi, st.length,
    st.inv_length); bonds.w and bonds.sp may be stored narrower (read widened to T).
    Blocks of one colour run in parallel and never share a node, split into st.parts runs of
    equal work; the result does not depend on the split. Adds to a, which kick_drift zeroes.
    A dead run (bonds.runs) is skipped (broken bonds cost nothing once the last of a run is gone);
    every other run takes one force pass (_pair_run, a yielded one reading its plastic stretch) and
    a booking pass (_settle) only in a step where one of its intact pairs yields or breaks: that is
    where the plastic stretch, the zero weight, the energies and the mirror-ghost shares are
    written (on a small plate most runs yield early and then mostly hold or unload elastically).

    The inner loop (_pair_run) covers one run, a row with one offset, with no branch, so that LLVM
    vectorises it; it has one division and one square root, and reads the row's pair block front
    to back. It indexes the whole component rows with unsigned offsets rather than taking views."""
    row_node, row_base, row_len, row_layer = st.row_node, st.row_base, st.row_len, st.row_layer
    layer_k, layer_start, lin_off = st.layer_k, st.layer_start, st.lin_off
    xi, length, inv_length = st.xi, st.length, st.inv_length
    block_start, color_start, parts, kind, ghosts_before = (st.block_start, st.color_start, st.parts, st.kind,
                                                            st.ghosts_before)
    w, sp, runs, e_plastic, e_broken = bonds.w, bonds.sp, bonds.runs, bonds.e_plastic, bonds.e_broken
    s_y, s_break, vol = law.yield_stretch, law.break_stretch, law.volume
    inv_rho = 1.0 / law.density
    T = u.dtype.type
    sy = T(s_y)
    sb = T(s_break)
    irho = T(inv_rho)
    ux, uy, uz = u[0], u[1], u[2]
    ax, ay, az = a[0], a[1], a[2]
    for color in range(2):
        c0, c1 = color_start[color], color_start[color + 1]
        for p in prange(parts):  # one run of blocks per thread, balanced by slot count
            for blk in range(part_start(row_base, block_start, w.shape[0], c0, c1, p, parts),
                             part_start(row_base, block_start, w.shape[0], c0, c1, p + 1, parts)):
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
                        if state == RUN_YIELDED:
                            n_event = _pair_run(n, iu, ju, bu, ux, uy, uz, ax, ay, az, w, sp, xk, yk, zk, L, iL, sy,
                                                sb, irho, True)
                        else:
                            n_event = _pair_run(n, iu, ju, bu, ux, uy, uz, ax, ay, az, w, sp, xk, yk, zk, L, iL, sy,
                                                sb, irho, False)
                        if n_event == 0:  # most runs in most steps: nothing to book
                            continue
                        ghost = ghosts_before[j0 + n] > ghosts_before[j0]  # a mirror ghost among the partners
                        if ghost and state == RUN_YIELDED:
                            epk, ebk, n_yield, n_intact = _settle(n, iu, ju, bu, ux, uy, uz, kind, w, sp, xk, yk, zk,
                                                                  L, iL, sy, sb, True, True)
                        elif ghost:
                            epk, ebk, n_yield, n_intact = _settle(n, iu, ju, bu, ux, uy, uz, kind, w, sp, xk, yk, zk,
                                                                  L, iL, sy, sb, True, False)
                        elif state == RUN_YIELDED:
                            epk, ebk, n_yield, n_intact = _settle(n, iu, ju, bu, ux, uy, uz, kind, w, sp, xk, yk, zk,
                                                                  L, iL, sy, sb, False, True)
                        else:
                            epk, ebk, n_yield, n_intact = _settle(n, iu, ju, bu, ux, uy, uz, kind, w, sp, xk, yk, zk,
                                                                  L, iL, sy, sb, False, False)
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
def elastic_energy(st, bonds, u, vol, out):
    """Elastic energy per node, J (out: (n,)): half of each intact pair's 1/2 c s_e^2 |xi| V_i V_j
    (Silling & Askari 2005) to each end, a pair with a mirror ghost counted half (it is shared with
    the mirrored quarter). st: Stencil, bonds: BondState, u in the arithmetic precision, vol: the
    volume of a point, m^3. Indexed like forces; dead runs hold no energy and are skipped."""
    row_node, row_base, row_len, row_layer = st.row_node, st.row_base, st.row_len, st.row_layer
    layer_k, layer_start, lin_off = st.layer_k, st.layer_start, st.lin_off
    xi, length, inv_length = st.xi, st.length, st.inv_length
    block_start, color_start, parts, kind = st.block_start, st.color_start, st.parts, st.kind
    w, sp, runs = bonds.w, bonds.sp, bonds.runs
    for i in prange(out.shape[0]):
        out[i] = 0.0
    ux, uy, uz = u[0], u[1], u[2]
    for color in range(2):
        c0, c1 = color_start[color], color_start[color + 1]
        for p in prange(parts):
            for blk in range(part_start(row_base, block_start, w.shape[0], c0, c1, p, parts),
                             part_start(row_base, block_start, w.shape[0], c0, c1, p + 1, parts)):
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
def intact_bonds(st, w, out):
    """Intact bonds per node, both ends of every pair counted (st: Stencil, w: pair weights,
    out: (n,))."""
    row_node, row_base, row_len, row_layer = st.row_node, st.row_base, st.row_len, st.row_layer
    layer_start, lin_off, layer_k = st.layer_start, st.lin_off, st.layer_k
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
