"""The lattice (engine/discretization/lattice.py): points, families, clamp ring, mirror ghosts and
the half stencil the time loop runs on, checked against closed forms and brute-force counts."""
import math

import numpy as np
import pytest

from engine import preset
from engine.discretization.lattice import (
    CLAMP,
    FREE,
    GHOST,
    VOID,
    block_points,
    build_bonds,
    family_reach,
    ghosts_before,
    half_offsets,
    make_offsets,
    plate_points,
    slot_bonds,
)
from engine.model import build_model
from engine.physics.constants import bulk_modulus, micromodulus
from engine.scene import Material, layer_count

STEEL = Material()
DX = 0.5e-3
M = 3.015          # the presets' delta / dx on the coarse lattice
T = 1e-3           # the paper's sheet
LAYERS = layer_count(T, DX)


def small_plate(span=6e-3, dx=DX, m=M, family="centre", mirror_x=False, mirror_y=False, thickness=T):
    """A small disc plate with its bonds (milliseconds to build)."""
    reach = family_reach(m, family) * dx
    pts = plate_points("disc", span, layer_count(thickness, dx), dx, reach, mirror_x=mirror_x, mirror_y=mirror_y)
    offs = make_offsets(dx, m, True, family)
    c = micromodulus(bulk_modulus(STEEL.youngs_modulus, STEEL.poisson_ratio), m * dx)
    bonds = build_bonds(pts, offs, c, STEEL.youngs_modulus, True)
    return pts, offs, bonds


def lattice_index(pts):
    """(3, n) integer lattice index (ix, iy, iz) of every node: x = (i + 1/2) dx."""
    return np.rint(pts.x / pts.dx - 0.5).astype(np.int64)


def columns_inside(radius, dx, n_half, shape="disc"):
    """Brute-force count of cell centres (i + 1/2) dx with rho <= radius, i in [-n_half, n_half)."""
    c = (np.arange(-n_half, n_half) + 0.5) * dx
    X, Y = np.meshgrid(c, c, indexing="ij")
    rho = np.hypot(X, Y) if shape == "disc" else np.maximum(np.abs(X), np.abs(Y))
    return int(np.count_nonzero(rho <= radius + 1e-12))


# ---------------------------------------------------------------- points and layers

@pytest.mark.parametrize("dx,layers", [(0.5e-3, 2), (0.25e-3, 4), (1e-3 / 3, 3), (0.2e-3, 5), (1e-3, 1)])
def test_layers_are_thickness_over_dx_at_cell_centres(dx, layers):
    pts = plate_points("disc", 4e-3, layer_count(T, dx), dx, 3 * dx)
    assert pts.shape[0] == layers == round(T / dx)
    z = pts.x[2, pts.material]
    # cell centres (iz + 1/2) dx: the sheet's faces at 0 and thickness lie half a cell outside
    np.testing.assert_allclose(np.unique(z), (np.arange(layers) + 0.5) * dx, rtol=1e-12)
    assert z.min() > 0.0 and z.max() < T


@pytest.mark.parametrize("shape", ["disc", "square"])
def test_points_per_layer_match_the_closed_form(shape):
    span, reach = 20e-3, M * DX  # the tiny plate
    pts = plate_points(shape, span, LAYERS, DX, reach)
    n_half = math.ceil((span / 2 + reach) / DX)
    per_layer_all = columns_inside(span / 2 + reach, DX, n_half, shape)
    per_layer_free = columns_inside(span / 2, DX, n_half, shape)
    layers = 2
    assert len(pts.material) == layers * per_layer_all
    assert np.count_nonzero(pts.kind == FREE) == layers * per_layer_free
    assert np.count_nonzero(pts.kind == CLAMP) == layers * (per_layer_all - per_layer_free)
    if shape == "square":  # a square of whole cells: (2 n)^2 columns, no staircase
        assert per_layer_free == (2 * round(span / 2 / DX)) ** 2


def test_free_volume_is_the_disc_within_the_staircase_bound():
    span, reach = 20e-3, M * DX
    pts = plate_points("disc", span, LAYERS, DX, reach)
    assert pts.volume == pytest.approx(DX**3, rel=1e-15)
    for radius, kinds in ((span / 2, (FREE,)), (span / 2 + reach, (FREE, CLAMP))):
        vol = np.count_nonzero(np.isin(pts.kind, kinds)) * pts.volume
        # every counted cell lies inside radius + dx/sqrt(2), every cell inside radius - dx/sqrt(2) is
        # counted: a rigorous bound on the staircase error of a lattice disc (measured 0.6 % on the span)
        h = DX / math.sqrt(2)
        assert math.pi * (radius - h) ** 2 * T <= vol <= math.pi * (radius + h) ** 2 * T


def test_mirror_models_hold_exactly_their_share_of_the_points():
    full = plate_points("disc", 20e-3, LAYERS, DX, M * DX)
    half = plate_points("disc", 20e-3, LAYERS, DX, M * DX, mirror_y=True)
    quarter = plate_points("disc", 20e-3, LAYERS, DX, M * DX, mirror_x=True, mirror_y=True)
    # index -i-1 mirrors i, so the lattice is symmetric about x = 0 and y = 0 and the split is exact
    assert len(full.material) == 2 * len(half.material) == 4 * len(quarter.material)
    for pts, sym in ((half, "half"), (quarter, "quarter")):
        x = pts.x[:, pts.material]
        assert np.all(x[1] > 0) and (sym == "half" or np.all(x[0] > 0))


def test_block_points_are_all_free():
    b = block_points(5, 4, 3, 1e-3, halo=2)
    assert np.count_nonzero(b.kind == FREE) == 60 and np.count_nonzero(b.kind == CLAMP) == 0
    assert b.shape == (3, 4 + 4, 5 + 4) and len(b.ghost_dst) == 0


# ---------------------------------------------------------------- the family of a point

@pytest.mark.parametrize("m", [2.0, 3.0, M, 3.77, 4.52])
def test_centre_family_is_exactly_the_lattice_ball_of_radius_delta(m):
    offs = make_offsets(DX, m, True, "centre")
    r = int(math.ceil(m)) + 1
    rng = range(-r, r + 1)
    # integer test: |ijk|^2 <= m^2 (boundary nodes at exactly delta belong, e.g. (2, 0, 0) at m = 2)
    brute = {(a, b, c) for a in rng for b in rng for c in rng if 0 < a * a + b * b + c * c <= m * m + 1e-9}
    assert {tuple(v) for v in offs.ijk} == brute
    np.testing.assert_allclose(offs.length, np.linalg.norm(offs.ijk, axis=1) * DX, rtol=1e-14)
    np.testing.assert_allclose(offs.xi, offs.ijk.T * DX, rtol=1e-14)


def test_family_sizes_quoted_in_docs_convergence():
    # docs/convergence.md: 178 lattice offsets (overlap) against 122 (centre) at m = 3.015
    assert len(make_offsets(DX, M, True, "centre").ijk) == 122
    assert len(make_offsets(DX, M, True, "overlap").ijk) == 178


def test_overlap_family_is_the_open_ball_of_radius_delta_plus_half_a_cell():
    m = 2.5  # delta + dx/2 = 3 dx exactly: (3, 0, 0) has no volume inside the horizon and is left out
    offs = make_offsets(DX, m, True, "overlap")
    lengths2 = (offs.ijk**2).sum(axis=1)
    assert lengths2.max() < 9 and not any((offs.ijk == [3, 0, 0]).all(axis=1))
    assert family_reach(m, "overlap") == 3.0 and family_reach(m, "centre") == m
    centre = {tuple(v) for v in make_offsets(DX, m, True, "centre").ijk}
    assert centre < {tuple(v) for v in offs.ijk}  # overlap adds partners, never drops one


@pytest.mark.parametrize("family", ["centre", "overlap"])
def test_partial_volume_is_the_linear_rule(family):
    offs = make_offsets(DX, M, True, family)
    delta = M * DX
    expected = np.clip((delta + 0.5 * DX - offs.length) / DX, 0.0, 1.0)
    np.testing.assert_allclose(offs.volume_factor, expected, rtol=1e-14)
    assert np.all(offs.volume_factor > 0.0)  # every partner holds some volume inside the horizon
    if family == "centre":  # |xi| <= delta: at least half of the partner's cell is inside
        assert offs.volume_factor.min() >= 0.5 - 1e-12
    uncorrected = make_offsets(DX, M, False, family)
    np.testing.assert_array_equal(uncorrected.volume_factor, 1.0)


@pytest.mark.parametrize("m", [M, 3.77, 4.52])
def test_overlap_family_volume_is_the_horizon_sphere(m):
    # the linear rule weighs the cells that straddle the sphere: their sum is 4/3 pi delta^3 to
    # within the rule's own error (measured 0.4-2.2 % at these m; 3 % bound)
    offs = make_offsets(1.0, m, True, "overlap")
    assert offs.volume_factor.sum() == pytest.approx(4 / 3 * math.pi * m**3, rel=0.03)
    # the centre family stops at delta and so holds less (0.90 of it at m = 3.015): the bond weights
    # are calibrated to the continuum afterwards (build_bonds), which is why this is not a defect
    assert make_offsets(1.0, m, True, "centre").volume_factor.sum() < offs.volume_factor.sum()


def test_half_offsets_take_one_of_each_pair():
    offs = make_offsets(DX, M, True)
    half = half_offsets(offs.ijk)
    index = {tuple(v): k for k, v in enumerate(offs.ijk)}
    for k, v in enumerate(offs.ijk):
        assert half[k] != half[index[tuple(-v)]]  # exactly one of +v, -v
    assert np.count_nonzero(half) == len(offs.ijk) // 2


# ---------------------------------------------------------------- clamp ring and families of the plate

@pytest.mark.parametrize("family", ["centre", "overlap"])
def test_the_clamp_ring_is_as_wide_as_the_farthest_partner(family):
    span = 6e-3
    pts, offs, bonds = small_plate(span=span, family=family)
    reach = family_reach(M, family) * DX
    rho = np.hypot(pts.x[0], pts.x[1])
    mat = pts.kind <= CLAMP
    np.testing.assert_array_equal(pts.kind[mat] == FREE, rho[mat] <= span / 2 + 1e-12)
    assert np.all(rho[pts.kind == CLAMP] <= span / 2 + reach + 1e-12)
    assert np.all(rho[pts.kind == VOID] > span / 2 + reach - 1e-12)
    # so every free point has its whole family: as many bonds as offsets that stay inside the sheet
    iz = lattice_index(pts)[2]
    dz = offs.ijk[:, 2]
    full_family = np.array([np.count_nonzero((z + dz >= 0) & (z + dz < pts.shape[0])) for z in range(pts.shape[0])])
    free = np.flatnonzero(pts.kind == FREE)
    np.testing.assert_array_equal(bonds.n_initial[free], full_family[iz[free]])
    # and no material point bonds to void
    assert np.all(pts.kind[bonds.nbr] != VOID)


def test_csr_bonds_link_the_offsets_they_name():
    pts, offs, bonds = small_plate()
    owner = np.repeat(np.arange(len(pts.kind)), np.diff(bonds.start))
    np.testing.assert_allclose(pts.x[:, bonds.nbr] - pts.x[:, owner], offs.xi[:, bonds.koff], atol=1e-12 * DX)
    # the linear offset of each lattice offset is that node step in the dense x-fastest array
    lin = np.array([pts.lin(*v) for v in offs.ijk])
    np.testing.assert_array_equal(bonds.lin_off, lin)
    np.testing.assert_array_equal(bonds.nbr, owner + bonds.lin_off[bonds.koff])
    assert bonds.n_initial.sum() == bonds.start[-1] == len(bonds.nbr)


def test_bond_weights_are_symmetric_and_positive():
    pts, offs, bonds = small_plate()
    owner = np.repeat(np.arange(len(pts.kind)), np.diff(bonds.start))
    w = {(int(i), int(j)): wt for i, j, wt in zip(owner, bonds.nbr, bonds.weight)}
    # w_ij = w_ji bit for bit: the partial volume depends on |xi|, the surface correction on the mean
    # of both ends' factors (a commutative sum)
    assert all(w[(j, i)] == wt for (i, j), wt in w.items())
    assert bonds.weight.min() > 0.0


def test_the_stencil_holds_every_pair_once_with_its_weight():
    pts, offs, bonds = small_plate()
    node, k = slot_bonds(bonds)
    sw = bonds.stencil_weight
    assert len(node) == len(sw)
    live = sw != 0.0
    partner = node + bonds.lin_off[k]
    pairs = list(zip(node[live].tolist(), partner[live].tolist()))
    assert len(set(pairs)) == len(pairs)  # no slot twice
    assert all(half_offsets(offs.ijk)[k[live]])  # stored from the node whose offset is in the half stencil
    owner = np.repeat(np.arange(len(pts.kind)), np.diff(bonds.start))
    csr = {(int(min(i, j)), int(max(i, j))): wt for i, j, wt in zip(owner, bonds.nbr, bonds.weight)}
    slots = {(min(i, j), max(i, j)): wt for (i, j), wt in zip(pairs, sw[live])}
    assert slots == csr  # the same pairs, each with its CSR weight
    # rows are contiguous runs of owner nodes, each pair block laid out as the docstring says
    assert np.all(np.diff(bonds.row_base) == (bonds.row_len * np.diff(bonds.layer_start)[bonds.row_layer])[:-1])


def test_ghosts_before_counts_mirror_ghosts():
    kind = np.array([FREE, GHOST, CLAMP, GHOST, GHOST, VOID], np.uint8)
    np.testing.assert_array_equal(ghosts_before(kind), [0, 0, 1, 1, 2, 3, 3])


# ---------------------------------------------------------------- mirror ghosts

@pytest.mark.parametrize("sym", ["half", "quarter"])
def test_mirror_ghosts_are_the_mirror_images_of_their_partners(sym):
    pts = plate_points("disc", 20e-3, LAYERS, DX, M * DX, mirror_x=(sym == "quarter"), mirror_y=True)
    src, dst, flip = pts.ghost_src, pts.ghost_dst, pts.ghost_flip.astype(float)
    assert len(dst) > 0 and np.all(pts.kind[dst] == GHOST) and np.all(pts.kind[src] <= CLAMP)
    assert np.count_nonzero(pts.kind == GHOST) == len(dst) == len(set(dst.tolist()))
    # a ghost sits where its partner's mirror image is: x, y negated per flip, z the same
    np.testing.assert_allclose(pts.x[0, dst], flip[:, 0] * pts.x[0, src], rtol=1e-14)
    np.testing.assert_allclose(pts.x[1, dst], flip[:, 1] * pts.x[1, src], rtol=1e-14)
    np.testing.assert_array_equal(pts.x[2, dst], pts.x[2, src])
    # flip -1 exactly across the mirror planes the ghost lies beyond (x = 0 only in a quarter model)
    np.testing.assert_array_equal(flip[:, 0] < 0, (pts.x[0, dst] < 0) & (sym == "quarter"))
    np.testing.assert_array_equal(flip[:, 1] < 0, pts.x[1, dst] < 0)
    # every node beyond a mirror plane whose image is material is a ghost (none missing in the halo)
    g = lattice_index(pts)
    beyond = (g[1] < 0) | ((g[0] < 0) if sym == "quarter" else False)
    img = np.stack([np.where((g[0] < 0) & (sym == "quarter"), -g[0] - 1, g[0]), np.where(g[1] < 0, -g[1] - 1, g[1]),
                    g[2]])
    mat_idx = {tuple(v) for v in g[:, pts.kind <= CLAMP].T.tolist()}
    should = beyond & np.array([tuple(v) in mat_idx for v in img.T.tolist()])
    np.testing.assert_array_equal(pts.kind == GHOST, should)


@pytest.fixture(scope="module")
def tiny_models():
    scene = preset("tiny")
    return {sym: build_model(scene, sym) for sym in ("full", "half", "quarter")}


@pytest.mark.parametrize("sym", ["half", "quarter"])
def test_a_mirror_model_bonds_exactly_as_the_full_plate(tiny_models, sym):
    """Each material node of a mirror model has the partners and bond weights of the same node of
    the full plate: ghosts stand in for the mirrored half and carry their partner's corrections."""
    full, part = tiny_models["full"], tiny_models[sym]

    def bonds_by_index(model):
        p, b = model.points, model.bonds
        g = lattice_index(p)
        out = {}
        for i in p.material:
            s0, s1 = b.start[i], b.start[i + 1]
            out[tuple(g[:, i])] = dict(zip(b.koff[s0:s1].tolist(), b.weight[s0:s1]))
        return out

    ref, got = bonds_by_index(full), bonds_by_index(part)
    assert len(got) == len(ref) * part.share
    worst = 0.0
    for idx, fam in got.items():
        assert fam.keys() == ref[idx].keys(), idx
        worst = max(worst, max(abs(w / ref[idx][k] - 1.0) for k, w in fam.items()))
    # the same sums in another order: the corrections agree to rounding (a few ulp)
    assert worst < 1e-13
