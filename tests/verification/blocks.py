"""Free blocks of material driven by the real kernels, for verification tests."""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from engine.discretization.lattice import (
    Bonds,
    Points,
    block_points,
    build_bonds,
    ghosts_before,
    make_offsets,
    run_states,
)
from engine.model import stable_dt
from engine.physics.bond_law import NEVER_YIELDS
from engine.physics.constants import bulk_modulus, micromodulus
from engine.scene import Material
from engine.solver.forces import elastic_energy
from engine.solver.integrate import run_steps
from engine.solver.state import P_Z, Body, BondLaw, BondState, Field, Mirror, Scratch, Stencil, body_state

STEEL = Material()


@dataclass
class Block:
    points: Points
    bonds: Bonds
    dt: float
    rho: float
    u: np.ndarray  # (3, n)
    v: np.ndarray
    a: np.ndarray
    w: np.ndarray
    sp: np.ndarray
    runs: np.ndarray

    @property
    def material(self) -> np.ndarray:
        return self.points.material

    def stencil(self) -> Stencil:
        b = self.bonds
        return Stencil(b.row_node, b.row_base, b.row_len, b.row_layer, b.layer_k, b.layer_start, b.lin_off,
                       b.offsets.xi, b.offsets.length, 1.0 / b.offsets.length, b.block_start, b.color_start,
                       self.points.kind, ghosts_before(self.points.kind), numba.get_num_threads())

    def bond_state(self) -> BondState:
        rows = len(self.bonds.row_node)
        return BondState(self.w, self.sp, self.runs, np.zeros(rows), np.zeros(rows))

    def elastic_density(self) -> np.ndarray:
        """(n,) elastic energy density of each node, J/m^3 (0 off material)."""
        out = np.zeros(len(self.points.kind))
        elastic_energy(self.stencil(), self.bond_state(), self.u, self.points.volume, out)
        return out / self.points.volume

    def step(self, n: int, s_y: float = NEVER_YIELDS, s_break: float = 2.0) -> None:
        """n free velocity-Verlet steps (no projectile), elastic bonds unless s_y/s_break are given."""
        p = self.points
        n_pts = len(p.kind)
        field = Field(p.x, self.u, self.u, self.v, self.a, p.movable)
        body = Body(body_state(1e3, 0.0, (0.0, 0.0)), 1.0, 0, 0.0065, 1.0, 0.0)  # far above: no contact
        assert body.state[P_Z] == 1e3
        scratch = Scratch(np.zeros(0, np.int64), np.zeros(n_pts, np.int64), np.zeros((3, n_pts)),
                          np.zeros((3, n_pts)))
        run_steps(n, self.dt, field, Mirror(p.ghost_dst, p.ghost_src, p.ghost_flip), self.stencil(),
                  self.bond_state(), BondLaw(s_y, s_break, self.rho, p.volume), body, scratch)

    def momentum(self) -> np.ndarray:
        return self.rho * self.points.volume * self.v.sum(axis=1)


def make_block(nx: int, ny: int, nz: int, dx: float = 1e-3, m: float = 3.015,
               surface_correction: bool = True, volume_correction: bool = True, family: str = "centre") -> Block:
    pts = block_points(nx, ny, nz, dx, halo=int(m + 1.5))
    offs = make_offsets(dx, m, volume_correction, family)
    c = micromodulus(bulk_modulus(STEEL.youngs_modulus, STEEL.poisson_ratio), m * dx)
    bonds = build_bonds(pts, offs, c, STEEL.youngs_modulus, surface_correction)
    n = len(pts.kind)
    dt = 0.8 * stable_dt(pts, bonds, STEEL.density)
    return Block(pts, bonds, dt, STEEL.density, np.zeros((3, n)), np.zeros((3, n)), np.zeros((3, n)),
                 bonds.stencil_weight.copy(), np.zeros_like(bonds.stencil_weight), run_states(bonds))


def lattice_index(block: Block) -> np.ndarray:
    """(3, n) integer lattice index (ix, iy, iz) of every node."""
    return np.rint(block.points.x / block.points.dx - 0.5).astype(int)
