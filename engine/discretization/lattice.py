"""Regular cubic lattice of material points and their bond families.

The lattice is stored dense, x fastest, with a halo of ceil(m) nodes around the material in x
and y, so that the neighbour of node i across lattice offset k is always node i + lin_off[k]:
bonds are indexed by offset (a half stencil: each pair once), the kernel's inner loop runs along
contiguous x rows and vectorises. Node kinds: material (free or clamped), void (no material:
weight 0 bonds) and, in a half or quarter model, mirror ghosts across y = 0 (and x = 0) whose displacement is
copied from their partner before each force evaluation (so mirror symmetry needs no special case
in the kernels beyond booking half the energy of a pair with a ghost).

Bond weights and the stable time step are computed once through a CSR list of directed bonds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numba import njit, prange

FREE, CLAMP, VOID, GHOST = 0, 1, 2, 3


@dataclass(frozen=True)
class Offsets:
    """Stencil of lattice offsets inside the horizon."""
    ijk: np.ndarray           # (K, 3) int lattice offsets
    xi: np.ndarray            # (3, K) reference bond vectors, m
    length: np.ndarray        # (K,) |xi|, m
    volume_factor: np.ndarray  # (K,) partial-volume fraction of the neighbour, -


@dataclass(frozen=True)
class Points:
    """Dense lattice nodes (material, void and ghost), x fastest: i = (iz * ny + iy) * nx + ix."""
    x: np.ndarray        # (3, n) reference positions, m
    kind: np.ndarray     # (n,) uint8 FREE, CLAMP, VOID, GHOST
    shape: tuple         # (nz, ny, nx)
    origin: tuple        # lattice index of node 0 (ix, iy, iz)
    dx: float
    volume: float        # dx^3, m^3
    ghost_dst: np.ndarray   # (g,) ghost nodes
    ghost_src: np.ndarray   # (g,) their material partners
    ghost_flip: np.ndarray  # (g, 2) int8 sign applied to u_x, u_y of the partner

    # bookkeeping of the node set, derived once per Points (read-only: every run shares it)
    @cached_property
    def material(self) -> np.ndarray:
        """(material points,) int64: the material nodes (free and clamped), in node order."""
        return np.flatnonzero(self.kind <= CLAMP)

    @cached_property
    def movable(self) -> np.ndarray:
        """(n,) uint8: 1 for nodes the integrator moves."""
        return (self.kind == FREE).astype(np.uint8)

    @cached_property
    def ghosts_before(self) -> np.ndarray:
        """(n+1,) int32: mirror ghosts among nodes [0, j) (ghosts_before())."""
        return ghosts_before(self.kind)

    def lin(self, di: int, dj: int, dk: int) -> int:
        nz, ny, nx = self.shape
        return (dk * ny + dj) * nx + di


@dataclass(frozen=True)
class Bonds:
    """Bond families of the material nodes: CSR of directed bonds (set-up, time step, counts) and
    the half stencil the time loop runs on."""
    start: np.ndarray      # (n+1,) CSR row pointers over all nodes (non-material rows empty)
    nbr: np.ndarray        # (nb,) int64 neighbour node
    koff: np.ndarray       # (nb,) int16 offset index
    weight: np.ndarray     # (nb,) c * V_j * volume factor * surface correction, N/m^4
    n_initial: np.ndarray  # (n,) int32 bonds per node at the start (for damage)
    offsets: Offsets
    # stencil layout: each pair once, from the node whose offset to the other is in the half
    # stencil (dz > 0, or dz = 0 and dy > 0, or dz = dy = 0 and dx > 0). Rows of contiguous nodes
    # (material, and mirror ghosts whose pairs with material nodes have no other owner) along x;
    # a row's pairs are one contiguous block: slot = row_base + q * row_len + t for the q-th
    # half-stencil offset valid in its layer.
    row_node: np.ndarray   # (R,) first node of the row
    row_base: np.ndarray   # (R,) first slot of the row's block in `stencil_weight`
    row_len: np.ndarray    # (R,)
    row_layer: np.ndarray  # (R,) iz of the row
    layer_k: np.ndarray    # half-stencil offsets valid in each layer, concatenated
    layer_start: np.ndarray  # (nz+1,) pointers into layer_k
    lin_off: np.ndarray    # (K,) int64 linear node offset of each lattice offset
    stencil_weight: np.ndarray  # (slots,) weight of each pair slot; 0 = no bond
    # rows in blocks of at least 2 ceil(m) lattice rows in y; blocks of one colour never touch
    # the same node, so they run in parallel without races, in a fixed order
    block_start: np.ndarray  # (B+1,) pointers into the row list (rows sorted by block)
    color_start: np.ndarray  # (3,) pointers into the block list: colour 0 blocks, colour 1 blocks

    # bookkeeping of the stencil, derived once per Bonds (read-only: a run copies what it mutates)
    @cached_property
    def initial_runs(self) -> np.ndarray:
        """(rows, max offsets per row) uint8: each run of pairs' state at the start (run_states())."""
        return run_states(self)

    @cached_property
    def slots(self) -> tuple[np.ndarray, np.ndarray]:
        """(node, offset k) of every stencil slot (slot_bonds()): built when first asked."""
        return slot_bonds(self)


def family_reach(m: float, family: str) -> float:
    """Farthest partner of the family in lattice spacings: m (centre) or m + 1/2 (overlap)."""
    return m + 0.5 if family == "overlap" else m


def make_offsets(dx: float, m: float, volume_correction: bool, family: str = "centre") -> Offsets:
    """Lattice offsets of the family: |xi| <= delta (centre), or every node whose cell of side dx
    overlaps the horizon sphere, |xi| < delta + dx/2 (overlap)."""
    reach = family_reach(m, family)
    r = int(math.ceil(reach))
    # centre: the old closed bound (with a tolerance for m given as a rounded ratio); overlap: an
    # open bound, a node at exactly delta + dx/2 has no volume inside the horizon
    bound = m * m + 1e-9 if family == "centre" else reach * reach - 1e-9
    ijk = np.array([(a, b, c) for c in range(-r, r + 1) for b in range(-r, r + 1) for a in range(-r, r + 1)
                    if 0 < a * a + b * b + c * c <= bound], dtype=np.int64)
    xi = np.ascontiguousarray(ijk.T.astype(np.float64) * dx)
    length = np.sqrt((xi**2).sum(axis=0))
    delta = m * dx
    if volume_correction:
        # linear partial volume: 1 inside delta - dx/2, (delta + dx/2 - |xi|)/dx beyond (Madenci & Oterkus 2014)
        vf = np.clip((delta + 0.5 * dx - length) / dx, 0.0, 1.0)
    else:
        vf = np.ones_like(length)
    return Offsets(ijk, xi, length, vf)


def _dense(material_xy: np.ndarray, free_xy: np.ndarray, lo_x: int, lo_y: int, nz: int, dx: float,
           halo: int, mirror_x: bool, mirror_y: bool) -> Points:
    """Dense node set from in-plane material/free masks (indexed [ix - lo_x, iy - lo_y])."""
    mx, my = material_xy.shape
    nx, ny = mx + 2 * halo, my + 2 * halo
    ox, oy = lo_x - halo, lo_y - halo  # lattice index of node column 0
    kind_xy = np.full((ny, nx), VOID, np.uint8)
    sub = np.where(material_xy.T, np.where(free_xy.T, FREE, CLAMP), VOID).astype(np.uint8)
    kind_xy[halo:halo + my, halo:halo + mx] = sub
    gd, gs, gf = [], [], []
    if mirror_x or mirror_y:  # mirror ghosts across x = 0 and/or y = 0: lattice index -i-1 mirrors i
        for jy in range(ny):
            for jx in range(nx):
                ix, iy = jx + ox, jy + oy
                gx, gy = mirror_x and ix < 0, mirror_y and iy < 0
                if not (gx or gy):
                    continue
                px, py = (-ix - 1 if gx else ix), (-iy - 1 if gy else iy)
                sx, sy = px - ox, py - oy
                if 0 <= sx < nx and 0 <= sy < ny and kind_xy[sy, sx] <= CLAMP:
                    kind_xy[jy, jx] = GHOST
                    gd.append((jy, jx))
                    gs.append((sy, sx))
                    gf.append((-1 if gx else 1, -1 if gy else 1))
    kind = np.repeat(kind_xy[None, :, :], nz, axis=0).ravel()
    iz, iy, ix = np.meshgrid(np.arange(nz), np.arange(ny) + oy, np.arange(nx) + ox, indexing="ij")
    x = np.stack([(ix.ravel() + 0.5) * dx, (iy.ravel() + 0.5) * dx, (iz.ravel() + 0.5) * dx])
    plane = nx * ny
    if gd:
        gd2, gs2 = np.array(gd), np.array(gs)
        d1 = gd2[:, 0] * nx + gd2[:, 1]
        s1 = gs2[:, 0] * nx + gs2[:, 1]
        ghost_dst = (np.arange(nz)[:, None] * plane + d1[None, :]).ravel()
        ghost_src = (np.arange(nz)[:, None] * plane + s1[None, :]).ravel()
        ghost_flip = np.tile(np.array(gf, np.int8), (nz, 1))
    else:
        ghost_dst = ghost_src = np.zeros(0, np.int64)
        ghost_flip = np.zeros((0, 2), np.int8)
    return Points(x=np.ascontiguousarray(x), kind=kind, shape=(nz, ny, nx), origin=(ox, oy, 0), dx=dx,
                  volume=dx**3, ghost_dst=ghost_dst.astype(np.int64), ghost_src=ghost_src.astype(np.int64),
                  ghost_flip=ghost_flip)


def plate_points(span_shape: str, span: float, layers: int, dx: float, reach: float,
                 mirror_x: bool = False, mirror_y: bool = False) -> Points:
    """The sheet of `layers` cell layers, z in [0, layers dx], at cell centres (i + 1/2) dx (a
    scene's count: Scene.layers); the free span is centred on the lattice origin and a ring outside
    it, as wide as the farthest partner of a family (reach, m), is clamped. mirror_x / mirror_y:
    keep only x > 0 / y > 0, with mirror ghosts across the plane."""
    half = 0.5 * span
    n_half = int(math.ceil((half + reach) / dx))
    nz = layers
    lo_x, lo_y = (0 if mirror_x else -n_half), (0 if mirror_y else -n_half)
    cx, cy = (np.arange(lo_x, n_half) + 0.5) * dx, (np.arange(lo_y, n_half) + 0.5) * dx
    X, Y = np.meshgrid(cx, cy, indexing="ij")
    rho = np.sqrt(X**2 + Y**2) if span_shape == "disc" else np.maximum(np.abs(X), np.abs(Y))
    material, free = rho <= half + reach + 1e-12, rho <= half + 1e-12
    return _dense(material, free, lo_x, lo_y, nz, dx, int(math.ceil(reach / dx - 1e-9)), mirror_x, mirror_y)


def block_points(nx: int, ny: int, nz: int, dx: float, halo: int = 4) -> Points:
    """A free rectangular block of nx*ny*nz material points (for verification tests)."""
    ones = np.ones((nx, ny), bool)
    return _dense(ones, ones, 0, 0, nz, dx, halo, False, False)


@njit(cache=True)
def _neighbours(kind, shape, ijk, counts, start, nbr, koff, fill):
    """Bond families of the material nodes: neighbours inside the grid that are not void.
    First pass (fill=False) counts them; second pass writes them from the CSR pointers."""
    nz, ny, nx = shape
    for iz in range(nz):
        for iy in range(ny):
            for ix in range(nx):
                i = (iz * ny + iy) * nx + ix
                if kind[i] > 1:
                    continue
                b = start[i]
                for k in range(ijk.shape[0]):
                    jx, jy, jz = ix + ijk[k, 0], iy + ijk[k, 1], iz + ijk[k, 2]
                    if 0 <= jx < nx and 0 <= jy < ny and 0 <= jz < nz:
                        j = (jz * ny + jy) * nx + jx
                        if kind[j] != 2:
                            if fill:
                                nbr[b] = j
                                koff[b] = k
                            b += 1
                counts[i] = b - start[i]


@njit(parallel=True, cache=True)
def _directional_energy(start, koff, w0, xi, length, out):
    """Strain energy density per node under unit uniaxial strain along x, y, z (small strain):
    bond stretch s = n_d^2, W_i = sum_j 1/4 c s^2 |xi| V_j fac (Madenci & Oterkus 2014, §4.2)."""
    for i in prange(start.shape[0] - 1):
        e0 = 0.0
        e1 = 0.0
        e2 = 0.0
        for b in range(start[i], start[i + 1]):
            k = koff[b]
            L = length[k]
            n0 = (xi[0, k] / L) ** 2
            n1 = (xi[1, k] / L) ** 2
            n2 = (xi[2, k] / L) ** 2
            q = 0.25 * w0[b] * L
            e0 += q * n0 * n0
            e1 += q * n1 * n1
            e2 += q * n2 * n2
        out[i, 0] = e0
        out[i, 1] = e1
        out[i, 2] = e2


@njit(parallel=True, cache=True)
def _corrected_weights(start, nbr, koff, xi, length, w0, g, weight):
    for i in prange(start.shape[0] - 1):
        for b in range(start[i], start[i + 1]):
            j = nbr[b]
            k = koff[b]
            L = length[k]
            s = 0.0
            for d in range(3):
                gd = 0.5 * (g[i, d] + g[j, d])
                s += (xi[d, k] / L / gd) ** 2
            # directional surface correction G = [sum_d (n_d / G_d)^2]^(-1/2) (Madenci & Oterkus 2014)
            weight[b] = w0[b] / math.sqrt(s)


def half_offsets(ijk: np.ndarray) -> np.ndarray:
    """(K,) bool: the offsets of the half stencil (one of each +-pair)."""
    dx, dy, dz = ijk[:, 0], ijk[:, 1], ijk[:, 2]
    return (dz > 0) | ((dz == 0) & (dy > 0)) | ((dz == 0) & (dy == 0) & (dx > 0))


def _stencil(points: Points, offs: Offsets, start, nbr, koff, weight):
    nz, ny, nx = points.shape
    halo = int(math.ceil(float(np.abs(offs.ijk).max())))
    owner_kind = (points.kind <= CLAMP) | (points.kind == GHOST)
    own = owner_kind.reshape(nz, ny, nx)
    dz = offs.ijk[:, 2]
    half = half_offsets(offs.ijk)
    valid: list[int] = []
    starts = [0]
    for iz in range(nz):
        valid.extend(np.flatnonzero(half & (iz + dz >= 0) & (iz + dz < nz)).tolist())
        starts.append(len(valid))
    layer_k, layer_start = np.array(valid, np.int64), np.array(starts, np.int64)
    kpos = np.full((nz, len(offs.length)), -1, np.int64)  # position q of offset k in its layer's list
    for iz in range(nz):
        ks = layer_k[layer_start[iz]:layer_start[iz + 1]]
        kpos[iz, ks] = np.arange(len(ks))
    block_w = 2 * halo
    rows = []  # (block, node, length, iz)
    for iz in range(nz):
        for iy in range(ny):
            cols = np.flatnonzero(own[iz, iy])
            if len(cols) == 0:
                continue
            # contiguous runs of one class (material or ghost): a row's energy share is uniform
            ghost = points.kind[(iz * ny + iy) * nx + cols] == GHOST
            cut = np.flatnonzero((np.diff(cols) > 1) | (np.diff(ghost.astype(np.int8)) != 0)) + 1
            for seg in np.split(cols, cut):
                rows.append((iy // block_w, (iz * ny + iy) * nx + seg[0], len(seg), iz))
    rows.sort(key=lambda r: (r[0] % 2, r[0], r[1]))  # colour, block, then lattice order
    blocks = np.array([r[0] for r in rows], np.int64)
    row_node = np.array([r[1] for r in rows], np.int64)
    row_len = np.array([r[2] for r in rows], np.int64)
    row_layer = np.array([r[3] for r in rows], np.int64)
    change = np.flatnonzero(np.diff(blocks)) + 1
    block_start = np.concatenate([[0], change, [len(rows)]]).astype(np.int64)
    block_id = blocks[block_start[:-1]]
    n_even = int(np.count_nonzero(block_id % 2 == 0))
    color_start = np.array([0, n_even, len(block_id)], np.int64)
    row_size = row_len * np.diff(layer_start)[row_layer]
    row_base = np.zeros(len(rows), np.int64)
    np.cumsum(row_size[:-1], out=row_base[1:])
    sw = np.zeros(int(row_size.sum()))
    row_of = -np.ones(len(points.kind), np.int64)
    pos_in_row = np.zeros(len(points.kind), np.int64)
    for r, (a, n) in enumerate(zip(row_node, row_len)):
        row_of[a:a + n] = r
        pos_in_row[a:a + n] = np.arange(n)
    # each CSR bond o -> j (offset k): a half-stencil offset makes o the pair's owner; otherwise the
    # owner is j, which is either material (its own CSR bond sets the slot) or a ghost (set here)
    o = np.repeat(np.arange(len(points.kind)), np.diff(start))
    k = koff.astype(np.int64)
    opposite = {tuple(v): i for i, v in enumerate(offs.ijk)}
    neg = np.array([opposite[tuple(-v)] for v in offs.ijk], np.int64)
    mine = half[k]
    to_ghost = ~mine & (points.kind[nbr] == GHOST)
    pair_owner = np.concatenate([o[mine], nbr[to_ghost]])
    pair_k = np.concatenate([k[mine], neg[k[to_ghost]]])
    pair_w = np.concatenate([weight[mine], weight[to_ghost]])
    r = row_of[pair_owner]
    slot = row_base[r] + kpos[row_layer[r], pair_k] * row_len[r] + pos_in_row[pair_owner]
    sw[slot] = pair_w
    lin_off = np.array([points.lin(int(a), int(b), int(c)) for a, b, c in offs.ijk], np.int64)
    return dict(row_node=row_node, row_base=row_base, row_len=row_len, row_layer=row_layer,
                layer_k=layer_k, layer_start=layer_start, lin_off=lin_off, stencil_weight=sw,
                block_start=block_start, color_start=color_start)


def ghosts_before(kind: np.ndarray) -> np.ndarray:
    """(n+1,) int32: mirror ghosts among nodes [0, j), so that a run of nodes [j0, j1) holds a
    ghost when ghosts_before[j1] > ghosts_before[j0]."""
    out = np.zeros(len(kind) + 1, np.int32)
    np.cumsum(kind == GHOST, out=out[1:])
    return out


RUN_ELASTIC, RUN_YIELDED, RUN_DEAD = 0, 1, 2  # state of a run of pairs (one row, one offset)


def run_states(bonds: Bonds) -> np.ndarray:
    """(rows, max offsets per row) uint8 initial state of each run of pairs: RUN_DEAD where the run
    holds no bond (pairs with partners off the plate, ghost-ghost pairs: 8 % of a quarter plate's
    slots), else RUN_ELASTIC. The time loop sets RUN_YIELDED once a pair of the run yields (it then
    reads the run's plastic stretch) and RUN_DEAD once its last bond breaks (it then skips it)."""
    n_q = np.diff(bonds.layer_start)
    out = np.full((len(bonds.row_node), int(n_q.max(initial=0))), RUN_DEAD, np.uint8)
    w = bonds.stencil_weight
    for r in range(len(bonds.row_node)):
        n, base = int(bonds.row_len[r]), int(bonds.row_base[r])
        q = int(n_q[bonds.row_layer[r]])
        alive = np.any(w[base:base + q * n].reshape(q, n) != 0.0, axis=1)
        out[r, :q] = np.where(alive, RUN_ELASTIC, RUN_DEAD)
    return out


def slot_bonds(bonds: Bonds) -> tuple[np.ndarray, np.ndarray]:
    """(node, offset k) of every stencil slot, for analyses outside the time loop."""
    node, k = [], []
    for r in range(len(bonds.row_node)):
        n, lay = int(bonds.row_len[r]), int(bonds.row_layer[r])
        ks = bonds.layer_k[bonds.layer_start[lay]:bonds.layer_start[lay + 1]]
        node.append(np.tile(np.arange(bonds.row_node[r], bonds.row_node[r] + n), len(ks)))
        k.append(np.repeat(ks, n))
    return (np.concatenate(node), np.concatenate(k)) if node else (np.zeros(0, np.int64),) * 2


def _clamp_as_bulk(points: Points, start: np.ndarray, g: np.ndarray) -> None:
    """The clamp holds a sheet that goes on under it: its outer rim is no free surface. Clamp nodes
    take the correction of the free node of their layer with the fullest family, so that free
    points next to the clamp see bulk material (and every free point of a layer the same bound)."""
    clamp = points.kind == CLAMP
    if not clamp.any():
        return
    nz, ny, nx = points.shape
    layer = np.arange(len(points.kind)) // (ny * nx)
    counts = np.diff(start)
    for iz in range(nz):
        free = np.flatnonzero((points.kind == FREE) & (layer == iz))
        if len(free):
            g[clamp & (layer == iz)] = g[free[np.argmax(counts[free])]]


def build_bonds(points: Points, offs: Offsets, micromodulus: float, youngs_modulus: float,
                surface_correction: bool) -> Bonds:
    """Bond families of all material nodes. Bond weights are calibrated so that every node (with
    the surface correction) or a fully surrounded node (without) carries the continuum strain
    energy of uniaxial strain, W = 1/2 C11 eps^2 with C11 = 6E/5 at nu = 1/4."""
    n = len(points.kind)
    ijk = offs.ijk
    counts = np.zeros(n, np.int64)
    start = np.zeros(n + 1, np.int64)
    _neighbours(points.kind, points.shape, ijk, counts, start, np.zeros(0, np.int64), np.zeros(0, np.int16), False)
    np.cumsum(counts, out=start[1:])
    nbr = np.empty(int(start[-1]), np.int64)
    koff = np.empty(int(start[-1]), np.int16)
    _neighbours(points.kind, points.shape, ijk, counts, start, nbr, koff, True)
    w0 = micromodulus * points.volume * offs.volume_factor[koff]
    target = 0.6 * youngs_modulus  # 1/2 C11 per unit strain^2, C11 = 6E/5 (nu = 1/4)
    if surface_correction:
        dens = np.zeros((n, 3))
        _directional_energy(start, koff, w0, offs.xi, offs.length, dens)
        g = np.ones((n, 3))
        mat = points.kind <= CLAMP
        d = dens[mat]
        # a direction with no bond component (e.g. z in a one-layer sheet) needs no correction
        g[mat] = np.divide(target, d, out=np.ones_like(d), where=d > 0)
        _clamp_as_bulk(points, start, g)
        g[points.ghost_dst] = g[points.ghost_src]  # a ghost is its partner's mirror image
    else:
        n4 = (offs.xi[0] / offs.length) ** 4
        bulk = 0.25 * micromodulus * points.volume * np.sum(offs.volume_factor * offs.length * n4)
        g = np.full((n, 3), target / bulk)
    weight = np.empty_like(w0)
    _corrected_weights(start, nbr, koff, offs.xi, offs.length, w0, g, weight)
    st = _stencil(points, offs, start, nbr, koff, weight)
    return Bonds(start=start, nbr=nbr, koff=koff, weight=weight, n_initial=counts.astype(np.int32),
                 offsets=offs, **st)
