"""Regular cubic lattice of material points and their bond families (CSR, full list).

Every directed bond i -> j stores the neighbour j, the lattice offset k (so the reference bond
vector xi is a table lookup, never stored per bond) and a mirror code: in a quarter model a
neighbour across the x = 0 or y = 0 plane is the mirror image of a real point, and its displacement
is that point's with the x (bit 0) or y (bit 1) component negated.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

MIRROR_X, MIRROR_Y = 1, 2


@dataclass(frozen=True)
class Offsets:
    """Stencil of lattice offsets inside the horizon."""
    ijk: np.ndarray   # (K, 3) int, lattice offsets
    xi: np.ndarray    # (K, 3) float64, reference bond vectors, m
    length: np.ndarray  # (K,) |xi|, m
    volume_factor: np.ndarray  # (K,) partial-volume fraction of the neighbour, -


@dataclass(frozen=True)
class Points:
    x: np.ndarray        # (n, 3) reference positions, m
    fixed: np.ndarray    # (n,) uint8, 1 = held by the clamp
    grid: np.ndarray     # (n, 3) int lattice indices
    volume: float        # dx^3, m^3 (uniform lattice)
    dx: float
    mirror_x: bool       # quarter model: x = 0 is a mirror plane
    mirror_y: bool


@dataclass(frozen=True)
class Bonds:
    start: np.ndarray    # (n+1,) int64 CSR row pointers (fixed points have empty rows)
    nbr: np.ndarray      # (nb,) int32 neighbour index
    koff: np.ndarray     # (nb,) int16 offset index into Offsets
    mirror: np.ndarray   # (nb,) uint8 mirror code of the neighbour
    weight: np.ndarray   # (nb,) float64 c * V_j * volume factor * surface correction, N/m^4
    n_initial: np.ndarray  # (n,) int32 bonds per point at the start (for damage)
    offsets: Offsets

    @property
    def count(self) -> int:
        return int(self.nbr.shape[0])


def make_offsets(dx: float, m: float, volume_correction: bool) -> Offsets:
    r = int(math.ceil(m))
    ijk = [(a, b, c) for a in range(-r, r + 1) for b in range(-r, r + 1) for c in range(-r, r + 1)
           if 0 < a * a + b * b + c * c <= m * m + 1e-9]
    ijk = np.array(ijk, dtype=np.int64)
    xi = ijk.astype(np.float64) * dx
    length = np.sqrt((xi**2).sum(axis=1))
    delta = m * dx
    if volume_correction:
        # linear partial volume: 1 inside delta - dx/2, (delta + dx/2 - |xi|)/dx beyond (Madenci & Oterkus 2014)
        vf = np.clip((delta + 0.5 * dx - length) / dx, 0.0, 1.0)
    else:
        vf = np.ones_like(length)
    return Offsets(ijk, xi, length, vf)


def plate_points(span_shape: str, span: float, thickness: float, dx: float, delta: float,
                 quarter: bool) -> Points:
    """Points at cell centres (i + 1/2) dx of the sheet z in [0, thickness]; the free span is centred
    on the axis and a ring of width delta outside it is fixed (the clamp)."""
    half = 0.5 * span
    n_half = int(math.ceil((half + delta) / dx))
    nz = max(1, round(thickness / dx))
    lo = 0 if quarter else -n_half
    ii = np.arange(lo, n_half)
    c = (ii + 0.5) * dx
    gx, gy, gz = np.meshgrid(ii, ii, np.arange(nz), indexing="ij")  # z fastest in memory
    X, Y = np.meshgrid(c, c, indexing="ij")
    if span_shape == "disc":
        rho = np.sqrt(X**2 + Y**2)
        inside, free = rho <= half + delta + 1e-12, rho <= half + 1e-12
    else:
        rho = np.maximum(np.abs(X), np.abs(Y))
        inside, free = rho <= half + delta + 1e-12, rho <= half + 1e-12
    sel = np.repeat(inside[:, :, None], nz, axis=2)
    grid = np.stack([gx[sel], gy[sel], gz[sel]], axis=1)
    x = (grid + 0.5) * dx
    fixed = (~np.repeat(free[:, :, None], nz, axis=2))[sel].astype(np.uint8)
    return Points(x=x, fixed=fixed, grid=grid, volume=dx**3, dx=dx, mirror_x=quarter, mirror_y=quarter)


def block_points(nx: int, ny: int, nz: int, dx: float) -> Points:
    """A free rectangular block of nx*ny*nz points (for verification tests)."""
    gx, gy, gz = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    grid = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
    return Points(x=(grid + 0.5) * dx, fixed=np.zeros(len(grid), np.uint8), grid=grid,
                  volume=dx**3, dx=dx, mirror_x=False, mirror_y=False)


@njit(cache=True)
def _lookup(index, lo, ix, iy, iz, mx, my):
    """Index of the point at lattice (ix, iy, iz) and the mirror code, or (-1, 0)."""
    code = 0
    if mx and ix < 0:
        ix = -ix - 1
        code |= 1
    if my and iy < 0:
        iy = -iy - 1
        code |= 2
    ix -= lo[0]
    iy -= lo[1]
    iz -= lo[2]
    if ix < 0 or iy < 0 or iz < 0 or ix >= index.shape[0] or iy >= index.shape[1] or iz >= index.shape[2]:
        return -1, 0
    return index[ix, iy, iz], code


@njit(cache=True)
def _count(grid, rows, index, lo, ijk, mx, my, counts):
    for r in range(rows.shape[0]):
        i = rows[r]
        c = 0
        for k in range(ijk.shape[0]):
            j, _ = _lookup(index, lo, grid[i, 0] + ijk[k, 0], grid[i, 1] + ijk[k, 1],
                           grid[i, 2] + ijk[k, 2], mx, my)
            if j >= 0:
                c += 1
        counts[i] = c


@njit(cache=True)
def _fill(grid, rows, index, lo, ijk, mx, my, start, nbr, koff, mirror):
    for r in range(rows.shape[0]):
        i = rows[r]
        b = start[i]
        for k in range(ijk.shape[0]):
            j, code = _lookup(index, lo, grid[i, 0] + ijk[k, 0], grid[i, 1] + ijk[k, 1],
                              grid[i, 2] + ijk[k, 2], mx, my)
            if j >= 0:
                nbr[b] = j
                koff[b] = k
                mirror[b] = code
                b += 1


def _csr(points: Points, offs: Offsets, rows: np.ndarray):
    grid = points.grid.astype(np.int64)
    lo = grid.min(axis=0) if len(grid) else np.zeros(3, np.int64)
    if points.mirror_x:
        lo[0] = 0
    if points.mirror_y:
        lo[1] = 0
    shape = grid.max(axis=0) - lo + 1
    index = -np.ones(tuple(int(s) for s in shape), dtype=np.int64)
    index[grid[:, 0] - lo[0], grid[:, 1] - lo[1], grid[:, 2] - lo[2]] = np.arange(len(grid))
    n = len(grid)
    counts = np.zeros(n, np.int64)
    _count(grid, rows, index, lo, offs.ijk, points.mirror_x, points.mirror_y, counts)
    start = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=start[1:])
    nb = int(start[-1])
    nbr = np.empty(nb, np.int32)
    koff = np.empty(nb, np.int16)
    mirror = np.empty(nb, np.uint8)
    _fill(grid, rows, index, lo, offs.ijk, points.mirror_x, points.mirror_y, start, nbr, koff, mirror)
    return start, nbr, koff, mirror, counts.astype(np.int32)


@njit(parallel=True, cache=True)
def _directional_energy(start, koff, w0, xi, length, out):
    """Strain energy density per point under unit uniaxial strain along x, y, z (small strain):
    bond stretch s = n_d^2, W_i = sum_j 1/4 c s^2 |xi| V_j fac (Madenci & Oterkus 2014, §4.2)."""
    for i in prange(start.shape[0] - 1):
        ex = 0.0
        ey = 0.0
        ez = 0.0
        for b in range(start[i], start[i + 1]):
            k = koff[b]
            L = length[k]
            nx2 = (xi[k, 0] / L) ** 2
            ny2 = (xi[k, 1] / L) ** 2
            nz2 = (xi[k, 2] / L) ** 2
            q = 0.25 * w0[b] * L
            ex += q * nx2 * nx2
            ey += q * ny2 * ny2
            ez += q * nz2 * nz2
        out[i, 0] = ex
        out[i, 1] = ey
        out[i, 2] = ez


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
                s += (xi[k, d] / L / gd) ** 2
            # directional surface correction G = [sum_d (n_d / G_d)^2]^(-1/2) (Madenci & Oterkus 2014)
            weight[b] = w0[b] / math.sqrt(s)


def build_bonds(points: Points, offs: Offsets, micromodulus: float, youngs_modulus: float,
                surface_correction: bool) -> Bonds:
    """Bond families of all free points. Bond weights are calibrated so that every point (with the
    surface correction) or a fully surrounded point (without) carries the continuum strain energy
    of uniaxial strain, W = 1/2 C11 eps^2 with C11 = 6E/5 at nu = 1/4."""
    n = len(points.x)
    all_rows = np.arange(n, dtype=np.int64)
    start, nbr, koff, mirror, counts = _csr(points, offs, all_rows)
    w0 = micromodulus * points.volume * offs.volume_factor[koff]
    target = 0.6 * youngs_modulus  # 1/2 C11 per unit strain^2, C11 = 6E/5 (nu = 1/4)
    if surface_correction:
        dens = np.empty((n, 3))
        _directional_energy(start, koff, w0, offs.xi, offs.length, dens)
        g = target / np.maximum(dens, 1e-300)
    else:
        n2 = (offs.xi / offs.length[:, None]) ** 2
        bulk = 0.25 * micromodulus * points.volume * np.sum(offs.volume_factor * offs.length * n2[:, 0] ** 2)
        g = np.full((n, 3), target / bulk)
    weight_all = np.empty_like(w0)
    _corrected_weights(start, nbr, koff, offs.xi, offs.length, w0, g, weight_all)
    # keep only the rows of free points: fixed points never move, so their own forces are unused
    keep = np.repeat(points.fixed == 0, counts)
    counts_free = np.where(points.fixed == 0, counts, 0)
    start_free = np.zeros(n + 1, np.int64)
    np.cumsum(counts_free, out=start_free[1:])
    return Bonds(start=start_free, nbr=nbr[keep], koff=koff[keep], mirror=mirror[keep],
                 weight=weight_all[keep], n_initial=counts_free.astype(np.int32), offsets=offs)
