"""Stiffness: an affine (uniform) strain must give the continuum strain energy density.

For bond-based PD with nu = 1/4, uniaxial strain eps along any direction n gives
W = 1/2 C11 eps^2 with C11 = 6E/5, i.e. an effective E = W / (0.6 eps^2).
"""
import numpy as np
import pytest
from blocks import STEEL, lattice_index, make_block

EPS = 1e-4
E = STEEL.youngs_modulus


def strain_along(n):
    n = np.asarray(n, float) / np.linalg.norm(n)
    return EPS * np.outer(n, n)


def effective_E(block, F):
    block.u[:] = F @ block.points.x
    return block.elastic_density() / (0.6 * EPS**2)


@pytest.fixture(scope="module", params=[True, False], ids=["surface-corrected", "uncorrected"])
def block(request):
    return request.param, make_block(14, 14, 14, surface_correction=request.param)


def regions(b):
    g = lattice_index(b)
    mat = b.points.kind == 0
    core = mat & np.all((g >= 4) & (g <= 9), axis=0)
    top_face = mat & (g[2] == 0) & np.all((g[:2] >= 4) & (g[:2] <= 9), axis=0)
    return core, top_face


def test_interior_recovers_E_along_lattice_axes(block):
    corrected, b = block
    core, _ = regions(b)
    for n in ([1, 0, 0], [0, 1, 0], [0, 0, 1]):
        e = effective_E(b, strain_along(n))[core]
        # calibrated along the axes: 1 % covers the residual variation of the corrected weights
        assert e.mean() == pytest.approx(E, rel=0.01)


def test_interior_off_axis_within_lattice_anisotropy(block):
    _, b = block
    core, _ = regions(b)
    e = effective_E(b, strain_along([1, 1, 0]))[core].mean()
    # the m = 3.015 cubic stencil is anisotropic: measured +5.2 % at 45 degrees; 7 % bound
    assert e == pytest.approx(E, rel=0.07)
    assert e > E  # and the sign of the anisotropy is that of the cubic stencil, not noise


def test_surface_correction_restores_in_plane_stiffness_of_a_face(block):
    corrected, b = block
    _, face = regions(b)
    for n in ([1, 0, 0], [1, 1, 0]):
        e = effective_E(b, strain_along(n))[face].mean()
        if corrected:
            assert e == pytest.approx(E, rel=0.03)  # measured 0.98 and 1.01
        else:
            assert e < 0.8 * E  # a face point misses ~30 % of its family (measured 0.71)


@pytest.mark.parametrize("family,bound", [("overlap", 0.02), ("centre", 0.08)])
def test_neighbour_family_sets_the_interior_anisotropy(family, bound):
    b = make_block(16, 16, 16, family=family)
    g = lattice_index(b)
    core = (b.points.kind == 0) & np.all((g >= 5) & (g <= 10), axis=0)
    e = [effective_E(b, strain_along(n))[core].mean() / E for n in ([1, 0, 0], [1, 1, 0], [1, 1, 1])]
    # an isotropic continuum gives the same E in every direction; the overlap family (partners out to
    # delta + dx/2) measured 1.003 / 0.992 / 0.988, the centre family 1.000 / 1.052 / 1.070
    assert max(abs(x - 1.0) for x in e) < bound
    if family == "centre":
        assert e[2] > e[1] > 1.04  # the centre family's cubic anisotropy, stiffest along the diagonal
