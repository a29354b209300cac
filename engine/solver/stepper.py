"""Stepper: the public stepping object of one run on a Model (build, advance, ledger, damage,
pieces, guards). The time loop (solver.timeloop), the bench and the tests drive it."""
from __future__ import annotations

import numba
import numpy as np
from numba import njit

from ..discretization.lattice import CLAMP, FREE
from ..errors import DRIFTED, SimulationError
from ..model import Model
from ..result import Snapshot
from ..scene import reach_limit, section_reach
from . import ledger as _ledger
from . import pieces as _pieces
from .contact import axis_r2, candidates
from .integrate import run_steps
from .state import (
    P_AXIS_X,
    P_AXIS_Y,
    P_T_FIRST,
    P_T_LAST,
    P_VX,
    P_VY,
    P_VZ,
    P_Z,
    Body,
    BondLaw,
    BondState,
    Field,
    Mirror,
    Scratch,
    Stencil,
    body_state,
    lateral_freedom,
)


class Stepper:
    """The arrays one run mutates, allocated once, as the bundles of solver.state."""

    def __init__(self, model: Model):
        self.model = model
        p, b, scene = model.points, model.bonds, model.scene
        n = len(p.kind)
        T = model.dtype
        u = np.zeros((3, n))
        uc = u if T is np.float64 else np.zeros((3, n), T)  # the displacement in the bond precision
        self.field = Field(p.x, u, uc, np.zeros((3, n)), np.zeros((3, n), T), p.movable)
        self.mirror = Mirror(p.ghost_dst, p.ghost_src, p.ghost_flip)
        w: np.ndarray = b.stencil_weight.astype(model.weight_dtype)
        rows = len(b.row_node)
        self.bonds = BondState(w, np.zeros(w.shape, model.plastic_dtype), b.initial_runs.copy(), np.zeros(rows),
                               np.zeros(rows))
        self.law = BondLaw(model.kernel_yield_stretch, model.constants.break_stretch, scene.material.density,
                           p.volume)
        proj = scene.projectile
        self.body = Body(body_state(scene.plate.thickness, proj.impact_velocity, scene.model_axis,
                                    proj.obliquity_deg),
                         model.model_mass, model.nose_code, 0.5 * proj.diameter, model.tan_half_angle,
                         proj.edge_radius, lateral_freedom(proj.obliquity_deg, model.symmetry))
        s0 = self.body.state
        self.v0 = (float(s0[P_VX]), float(s0[P_VY]), float(s0[P_VZ]))  # initial velocity, m/s
        self._clamp = np.flatnonzero(p.kind == CLAMP).astype(np.int64)  # the clamp's reaction (momentum)
        self.whole = _ledger.Whole(model.share, proj.mass, _ledger.impact_energy(proj.mass, proj.impact_velocity))
        self._stencil = Stencil(b.row_node, b.row_base, b.row_len, b.row_layer, b.layer_k, b.layer_start,
                                b.lin_off, b.offsets.xi.astype(T), b.offsets.length.astype(T),
                                (1.0 / b.offsets.length).astype(T), b.block_start, b.color_start, p.kind,
                                p.ghosts_before, 1)
        self._index = np.zeros(n, np.int64)  # contact scratch: points moved this step, their impulse
        self._impulse = np.zeros((3, n))
        self._a_cand = np.zeros((3, n))
        self._energy = np.zeros(n)
        self._intact = np.zeros(n, np.int32)
        self.steps = 0
        self.vmax = 0.0  # fastest point of the sheet after the last chunk, m/s (sizes the contact search)
        self._reference: np.ndarray | None = None  # (material points, 3) m, built when first asked

    # --- state -------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self.steps * self.model.dt

    @property
    def speed(self) -> float:
        """Projectile speed along the flight direction, m/s (negative: moving back)."""
        return -float(self.body.state[P_VZ])

    @property
    def velocity(self) -> tuple[float, float, float]:
        """The projectile's velocity (x, y, z), m/s (a normal impact: (0, 0, -speed))."""
        s = self.body.state
        return float(s[P_VX]), float(s[P_VY]), float(s[P_VZ])

    @property
    def lateral_speed(self) -> float:
        """|(V_x, V_y)|, m/s: 0 in a normal impact."""
        s = self.body.state
        return float(np.hypot(s[P_VX], s[P_VY]))

    @property
    def axis(self) -> tuple[float, float]:
        """The projectile's axis now, in the lattice's frame, m (an oblique impact's drifts along +x)."""
        s = self.body.state
        return float(s[P_AXIS_X]), float(s[P_AXIS_Y])

    @property
    def tip_z(self) -> float:
        """Height of the projectile's tip, m (the back face of the sheet at 0)."""
        return float(self.body.state[P_Z])

    @property
    def contact_times(self) -> tuple[float, float]:
        """(first, last) time of an axial contact impulse, s (-1: none yet)."""
        s = self.body.state
        return float(s[P_T_FIRST]), float(s[P_T_LAST])

    def stencil(self, parts: int | None = None) -> Stencil:
        """The stencil bundle, its blocks split over `parts` threads (default: Numba's count now)."""
        return self._stencil._replace(parts=parts or numba.get_num_threads())

    def positions(self) -> np.ndarray:
        """(3, n) current positions, m."""
        return self.model.points.x + self.field.u

    # --- stepping ----------------------------------------------------------------------------
    def advance(self, n_steps: int, opening: bool = True, closing: bool = True) -> int:
        """n_steps of the time loop; returns the points in contact at the last step.

        One chunk may be advanced in parts, advance(k1, closing=False), advance(k2, opening=False,
        closing=False), ..., advance(kn, opening=False), with the arithmetic of advance(k1 + ... + kn):
        the inner half kicks stay fused (integrate.run_steps). Between parts the velocities are
        half-step ones, so the ledger, the guards and vmax wait for the closing part. Each part
        looks for contact candidates afresh over its own steps; the search is conservative, so the
        points touched, and the results, are the same as in one call."""
        m = self.model
        cand = candidates(m.points.x, self.field.u, m.points.kind, m.points.dx, self.body.state, self.body.radius,
                          n_steps * m.dt, self.vmax)
        scratch = Scratch(cand, self._index, self._impulse, self._a_cand, self._clamp)
        n_in = run_steps(n_steps, m.dt, self.field, self.mirror, self.stencil(), self.bonds, self.law, self.body,
                         scratch, opening, closing)
        self.steps += n_steps
        if closing:
            self.vmax = self.max_speed()
        return n_in

    # --- what the state says -----------------------------------------------------------------
    def ledger(self, elastic: bool = True) -> dict:
        """Energies of the whole plate, J, and the balance errors (solver.ledger; elastic=False:
        the terms but the elastic energy, which takes a full bond pass, and no errors)."""
        return _ledger.ledger(self.whole, self.stencil(), self.field, self.bonds, self.body, self.law, self._energy,
                              elastic)

    def momentum(self) -> dict:
        """The momentum balance in x, y, z of the whole plate and projectile, N s (solver.ledger.momentum;
        between chunks: full-step velocities)."""
        return _ledger.momentum(self.whole, self.field, self.body, self.law, self._clamp, self.model.dt, self.v0)

    def damage(self) -> np.ndarray:
        """(n,) 1 - intact / initial bonds per node (0 off material)."""
        return _ledger.damage(self.stencil(), self.bonds.w, self.model.bonds.n_initial, self._intact)

    def max_speed(self) -> float:
        """Fastest point of the sheet, m/s (NaN if a velocity is not finite)."""
        return float(_max_speed(self.field.v))

    def pieces(self) -> tuple[np.ndarray, np.ndarray]:
        """((n,) bool joined to the clamp, (n,) piece label of each node)."""
        return _pieces.pieces(self.model.points, self.model.bonds, self.bonds.w, self.model.bonds.slots)

    def cleared(self, z_top: float) -> bool:
        """Nothing attached to the clamp lies within the projectile's radius below height z_top, m."""
        y = self.positions()
        r2 = axis_r2(y, self.body.state)
        s = self.body.state
        if self.lateral_speed != 0.0 and s[P_VZ] < 0.0:
            # an oblique projectile sweeps a slanted cylinder: below its tip the axis lies where it will
            # be when the tip gets there, moved by V_lat / |V_z| per metre of depth (straight flight)
            depth = np.maximum(s[P_Z] - y[2], 0.0)
            r2 = ((y[0] - s[P_AXIS_X] - s[P_VX] / -s[P_VZ] * depth) ** 2
                  + (y[1] - s[P_AXIS_Y] - s[P_VY] / -s[P_VZ] * depth) ** 2)
        # the slots are the model's, built when the stop rule first asks (every half quiet window
        # until the way is clear)
        return _pieces.cleared(self.model.points, self.model.bonds, self.bonds.w, self.model.bonds.slots, y,
                               r2, self.body.radius, z_top)

    def detached(self) -> tuple[float, float]:
        """(mass of all free material no longer joined to the clamp, mass of its largest piece), kg,
        for the whole plate: times 1/share, exact for a piece across the mirror planes (a plug),
        its mirror images counted with it for a piece off them."""
        attached, label = self.pieces()
        loose = (self.model.points.kind == FREE) & ~attached
        count = int(np.count_nonzero(loose))
        largest = int(np.bincount(label[loose]).max()) if count else 0
        rho, vol, share = self.law.density, self.law.volume, self.model.share
        return count * rho * vol / share, largest * rho * vol / share

    def footprint_damage(self) -> float:
        """How near the sheet under the projectile is to giving way, -: the larger of the mean damage of
        the free points under its section (a hemispherical or conical nose breaks the sheet there
        first) and of the most damaged ring, one dx wide, between half its radius and its radius plus
        one horizon (a blunt nose shears a ring at its edge). Rings nearer the axis hold too few points
        to say anything alone."""
        return max(self._footprint_profile())

    def _footprint_profile(self) -> tuple[float, float]:
        """(mean damage under the section, mean damage of the worst outer ring), -."""
        p, scene = self.model.points, self.model.scene
        ax, ay = scene.model_axis if self.body.lateral == 0 else self.axis  # oblique: where the axis is now
        r = np.hypot(p.x[0] - ax, p.x[1] - ay)
        radius = 0.5 * scene.projectile.diameter
        free, d = p.kind == FREE, self.damage()
        under = free & (r < radius)
        outer = free & (r >= 0.5 * radius) & (r < radius + scene.horizon)
        mean = float(np.mean(d[under])) if np.any(under) else 0.0
        if not np.any(outer):
            return mean, 0.0
        ring = (r[outer] / p.dx).astype(np.int64)
        count = np.bincount(ring)
        rings = np.bincount(ring, weights=d[outer])[count > 0] / count[count > 0]
        return mean, float(rings.max())

    def reference(self) -> np.ndarray:
        """(material points, 3) reference positions, m: one array for every snapshot and the result."""
        if self._reference is None:
            self._reference = np.ascontiguousarray(self.model.points.x[:, self.model.points.material].T)
        return self._reference

    def snapshot(self) -> Snapshot:
        """The material points now (between chunks: full-step velocities)."""
        mat = self.model.points.material
        return Snapshot(time=self.time, displacement=np.ascontiguousarray(self.field.u[:, mat].T),
                        velocity=np.ascontiguousarray(self.field.v[:, mat].T), damage=self.damage()[mat],
                        reference=self.reference())

    def fixed(self) -> np.ndarray:
        """(material points,) uint8: 1 for clamped points."""
        mat = self.model.points.material
        return (self.model.points.kind[mat] == CLAMP).astype(np.uint8)

    def check(self, energy: dict | None) -> None:
        """Guards after a chunk: raises SimulationError, saying what to change, on a non-finite
        state, a point faster than the stability limit, or an energy balance error over
        numerics.max_energy_error. energy: this state's ledger (None: not booked on this chunk,
        the energy test waits for the next booked one)."""
        m, f = self.model, self.field
        where = f"at step {self.steps} (t = {self.time * 1e6:.2f} us)"
        vmax = self.max_speed()  # NaN where a velocity is not finite
        if not (np.isfinite(self.body.state).all() and _finite(f.u) and vmax >= 0.0):
            raise SimulationError(f"non-finite state {where}: lower numerics.dt_safety or use a finer numerics.dx")
        vlim = 0.25 * m.points.dx / m.dt
        if vmax > vlim:
            raise SimulationError(
                f"a point moves at {vmax:.4g} m/s {where}, over the stability limit dx/(4 dt) = {vlim:.4g} m/s: "
                f"lower numerics.dt_safety")
        if self.body.lateral > 0:
            # the shank is long (modelled without end): once the nose is through, its section lies in the
            # sheet's plane wherever the axis drifts, so a section within one horizon of the clamp, whose
            # contact is not modelled, is refused whatever the tip's height (the plate centre is the
            # lattice's origin, the frame of the axis)
            ax, ay = self.axis
            reach = section_reach(m.scene, ax, ay)
            if reach > reach_limit(m.scene):
                raise SimulationError(
                    f"{DRIFTED} to x = {ax * 1e3:.3g} mm {where}: its section reaches "
                    f"{reach * 1e3:.3g} mm from the plate centre, within one horizon of the clamp, whose contact "
                    f"is not modelled: lower projectile.obliquity_deg, move projectile.axis_x towards -x or use a "
                    f"larger plate.span_diameter")
        lim = m.scene.numerics.max_energy_error
        if energy is not None and energy["balance_error"] > lim:
            raise SimulationError(
                f"energy balance error {energy['balance_error']:.3g} over numerics.max_energy_error = {lim} {where}: "
                f"lower numerics.dt_safety (now {m.scene.numerics.dt_safety:g}; the error falls with it, about in "
                f"proportion for the ductile law: docs/results.md, 'Energy guard') or use a finer numerics.dx")


@njit(cache=True)
def _max_speed(v):
    """max_i |v_i| of a (3, n) velocity, m/s, summed as np.sum(v * v, axis=0); NaN if one is not finite."""
    top = 0.0
    for i in range(v.shape[1]):
        s2 = v[0, i] * v[0, i] + v[1, i] * v[1, i] + v[2, i] * v[2, i]
        if not np.isfinite(s2):
            return np.nan
        top = max(top, s2)
    return np.sqrt(top)


@njit(cache=True)
def _finite(a):
    """Every entry of a 2-D array is finite."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if not np.isfinite(a[i, j]):
                return False
    return True
