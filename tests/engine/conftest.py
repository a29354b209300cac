"""Shared helpers for engine tests: free blocks of material driven by the real kernels."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from engine.discretization.lattice import block_points, build_bonds, make_offsets
from engine.model import stable_dt
from engine.physics.constants import DUCTILE, micromodulus
from engine.scene import Material
from engine.solver import kernels as K

STEEL = Material()


@dataclass
class Block:
    points: object
    bonds: object
    dt: float
    rho: float
    u: np.ndarray
    v: np.ndarray
    a: np.ndarray
    w: np.ndarray
    sp: np.ndarray

    def elastic_density(self) -> np.ndarray:
        """Elastic energy per point divided by its volume, J/m^3."""
        out = np.empty(len(self.points.x))
        b = self.bonds
        K.elastic_energy(b.start, b.nbr, b.koff, b.mirror, b.offsets.xi, b.offsets.length, self.points.fixed,
                         self.w, self.sp, self.u, self.points.volume, out)
        return out / self.points.volume

    def step(self, n: int, s_y: float = 1.0, s_break: float = 2.0) -> None:
        """n free velocity-Verlet steps (no projectile), elastic bonds unless s_y/s_break are given."""
        b, p = self.bonds, self.points
        proj = np.array([1e3, 0.0, 0.0, 0.0])  # a projectile far above: no contact
        n_pts = len(p.x)
        K.run_steps(n, self.dt, p.x, self.u, self.v, self.a, p.fixed, np.zeros(0, np.int64),
                    b.start, b.nbr, b.koff, b.mirror, b.offsets.xi, b.offsets.length, self.w, self.sp,
                    DUCTILE, s_y, s_break, self.rho, p.volume, np.zeros(n_pts), np.zeros(n_pts), proj, 1.0,
                    0, 0.0065, 1.0, 0.0, np.zeros(n_pts, np.int64), np.zeros((n_pts, 3)))

    def momentum(self) -> np.ndarray:
        return self.rho * self.points.volume * self.v.sum(axis=0)


def make_block(nx: int, ny: int, nz: int, dx: float = 1e-3, m: float = 3.015,
               surface_correction: bool = True, volume_correction: bool = True) -> Block:
    pts = block_points(nx, ny, nz, dx)
    offs = make_offsets(dx, m, volume_correction)
    bonds = build_bonds(pts, offs, micromodulus(STEEL, m * dx), STEEL.youngs_modulus, surface_correction)
    n = len(pts.x)
    dt = 0.8 * stable_dt(pts, bonds, STEEL.density)
    return Block(pts, bonds, dt, STEEL.density, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)),
                 bonds.weight.copy(), np.zeros(bonds.count))


@pytest.fixture(scope="session")
def tiny_hemi_150():
    """One tiny-preset perforation, shared by the tests that only read its result."""
    from engine import preset, simulate

    return simulate(preset("tiny", nose="hemispherical", impact_velocity=150.0))
