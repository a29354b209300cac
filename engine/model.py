"""Model: a Scene discretised and checked, ready to run (lattice, bonds, constants, time step)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit, prange

from .discretization.lattice import FREE, Bonds, Points, block_points, build_bonds, make_offsets, plate_points
from .errors import SceneError
from .physics.bond_law import NEVER_YIELDS
from .physics.constants import DUCTILE, BondConstants, brittle_constants, bulk_modulus, ductile_constants
from .physics.nose import NOSE_CODES
from .scene import MIN_DT_FRACTION, SHARE, Scene, mirror_allowed, resolve_symmetry


@dataclass(frozen=True)
class Model:
    scene: Scene
    symmetry: str          # 'full', 'half' (mirror plane y = 0) or 'quarter'
    points: Points
    bonds: Bonds
    constants: BondConstants
    dt_stable: float       # s
    dt: float              # s
    n_steps: int           # steps to the cap (scene.cap_time); a run stops earlier once decided
    share: float           # fraction of the plate the model holds (1, 1/2 or 1/4)

    @property
    def model_mass(self) -> float:
        """Projectile mass carried by the model (its share of it: a quarter in a quarter model), kg."""
        return self.scene.projectile.mass * self.share

    @property
    def n_bonds(self) -> int:
        """Directed bonds of the material points (each pair counts twice)."""
        return int(self.bonds.n_initial.sum())

    @property
    def dtype(self) -> type:
        """Precision of the bond arithmetic (and of the displacement copy the kernel reads)."""
        return np.float32 if self.scene.numerics.precision == "float32" else np.float64

    @property
    def weight_dtype(self) -> type:
        """Storage precision of the bond weights (constant per bond: float32 perturbs each bond's
        stiffness by at most 6e-8 of itself)."""
        return np.float64 if self.scene.numerics.precision == "float64" else np.float32

    @property
    def plastic_dtype(self) -> type:
        """Storage precision of the plastic stretch (state that flows: float32 only in float32)."""
        return np.float32 if self.scene.numerics.precision == "float32" else np.float64

    @property
    def kernel_yield_stretch(self) -> float:
        """Yield stretch handed to the kernel: a brittle bond is a ductile one that never yields."""
        return self.constants.yield_stretch if self.constants.law == DUCTILE else NEVER_YIELDS

    @property
    def nose_code(self) -> int:
        return NOSE_CODES[self.scene.projectile.nose]

    @property
    def tan_half_angle(self) -> float:
        return math.tan(math.radians(self.scene.projectile.cone_angle_deg) / 2)


def scene_constants(scene: Scene) -> BondConstants:
    """Bond constants at the scene's horizon (s_u scaled when the fracture energy is held fixed)."""
    m = scene.material
    bulk = bulk_modulus(m.youngs_modulus, m.poisson_ratio)
    if m.bond_law == "brittle":
        return brittle_constants(m.youngs_modulus, m.fracture_toughness, bulk, scene.horizon)
    return ductile_constants(bulk, scene.horizon, m.yield_stretch, scene.ultimate_stretch)


@njit(parallel=True, cache=True, error_model="numpy")
def stable_dt_per_point(start, koff, length, weight, rho, out):
    """dt_i = sqrt(2 rho / sum_j V_j c_ij / |xi_ij|) (Silling & Askari 2005); weight holds c V_j."""
    for i in prange(start.shape[0] - 1):
        s = 0.0
        for b in range(start[i], start[i + 1]):
            s += weight[b] / length[koff[b]]
        out[i] = math.sqrt(2.0 * rho / s) if s > 0.0 else np.inf


def _dt_per_point(points: Points, bonds: Bonds, density: float) -> np.ndarray:
    out = np.empty(len(points.kind))
    stable_dt_per_point(bonds.start, bonds.koff, bonds.offsets.length, bonds.weight, density, out)
    return out


def stable_dt(points: Points, bonds: Bonds, density: float) -> float:
    return float(_dt_per_point(points, bonds, density)[points.kind == FREE].min())


def stable_dt_bound(scene: Scene) -> float:
    """The Silling-Askari bound of the sheet without building it, s (cheap: for checking a scene
    before it is queued). Every free point has a full in-plane family of free or clamped points,
    and clamp nodes carry bulk corrections, so the bound depends only on the layer: the centre
    column of a patch of (4r+1)^2 columns (neighbours of neighbours complete) gives it exactly."""
    num, mat = scene.numerics, scene.material
    return _patch_bound(scene.effective_dx, scene.horizon_factor_used, num.volume_correction, num.family,
                        scene.layers, scene_constants(scene).micromodulus, mat.youngs_modulus,
                        num.surface_correction, mat.density)


# The patch takes ~40 ms (tiny) to ~1 s to build and every POST /jobs checks its scene's time step:
# remembered per discretisation and material (the projectile does not enter the bound).
@lru_cache(maxsize=256)
def _patch_bound(dx: float, m: float, volume_correction, family, layers: int, micromodulus: float,
                 youngs_modulus: float, surface_correction, density: float) -> float:
    offs = make_offsets(dx, m, volume_correction, family)
    r = int(np.abs(offs.ijk).max())
    n = 4 * r + 1
    patch = block_points(n, n, layers, dx, halo=r)
    bonds = build_bonds(patch, offs, micromodulus, youngs_modulus, surface_correction)
    out = _dt_per_point(patch, bonds, density)
    nz, ny, nx = patch.shape
    return float(out[np.arange(nz) * (ny * nx) + (ny // 2) * nx + nx // 2].min())


def dt_range(bound: float) -> tuple[float, float]:
    """(smallest, largest) numerics.dt accepted for a stable bound, s."""
    return MIN_DT_FRACTION * bound, bound


def check_time_step(scene: Scene, bound: float) -> float:
    """The time step the scene runs with, s, against the stable bound; raises SceneError with what
    to change."""
    num, dx = scene.numerics, scene.effective_dx
    lo, hi = dt_range(bound)
    if num.dt is not None and num.dt > hi:
        raise SceneError(
            f"numerics.dt ({num.dt:.4g} s) is above the stable bound {bound:.4g} s for dx = {dx:.4g} m: "
            f"use numerics.dt <= {bound:.4g} or leave it unset")
    if num.dt is not None and num.dt < lo:
        raise SceneError(
            f"numerics.dt ({num.dt:.4g} s) is below {MIN_DT_FRACTION} x the stable bound {bound:.4g} s for "
            f"dx = {dx:.4g} m: use numerics.dt in [{lo:.4g}, {hi:.4g}] s or leave it unset")
    if num.dt is None and num.dt_safety < MIN_DT_FRACTION:
        raise SceneError(
            f"numerics.dt_safety ({num.dt_safety:.4g}) is below {MIN_DT_FRACTION}: use numerics.dt_safety in "
            f"[{MIN_DT_FRACTION}, 1]")
    dt = num.dt if num.dt is not None else num.dt_safety * bound
    # a point of the sheet must not be crossed by the projectile in one step
    if scene.projectile.impact_velocity * dt > 0.25 * dx:
        raise SceneError(
            f"projectile.impact_velocity ({scene.projectile.impact_velocity} m/s) moves the projectile "
            f"more than dx/4 per step (dt = {dt:.3g} s): lower numerics.dt_safety or the velocity")
    return dt


def lowest_impact_velocity(scene: Scene) -> float:
    """The slowest impact the lattice resolves, m/s: the nose advancing one spacing (numerics.dx)
    along the plate normal before the cap, dx / (cap cos(obliquity)), rounded up to the 4 significant
    digits every message prints (so the speed a message names is accepted). Slower, nothing the model
    resolves happens, and near float64's smallest speeds E0 = M v^2 / 2 underflows and only the
    energy guard (whose advice is the time step) would stop it."""
    exact = scene.numerics.dx / (scene.cap_time * math.cos(math.radians(scene.projectile.obliquity_deg)))
    step = 10.0 ** (math.floor(math.log10(exact)) - 3)
    return float(f"{math.ceil(exact / step * (1.0 - 1e-12)) * step:.4g}")  # the guard: x/step = 5000.000...1


def check_impact(scene: Scene) -> None:
    """Refuse an impact slower than lowest_impact_velocity; raises SceneError naming the field. The
    entry points ask it (CLI, sweep plans, HTTP intake); build_model does not, so a benchmark may time
    a few steps of a short cap."""
    v, dx, cap = scene.projectile.impact_velocity, scene.numerics.dx, scene.cap_time
    lowest = lowest_impact_velocity(scene)
    if v < lowest:
        cap_name = "numerics.end_time" if scene.numerics.end_time is not None else "numerics.max_time"
        raise SceneError(
            f"projectile.impact_velocity ({v:.4g} m/s) moves the nose less than one lattice spacing (numerics.dx "
            f"= {dx:g} m) towards the sheet before the cap ({cap_name} = {cap:g} s): nothing the model resolves "
            f"would happen; "
            f"use at least {lowest:.4g} m/s (up to 1500), a longer {cap_name} or a smaller numerics.dx")


def build_model(scene: Scene, symmetry: str | None = None) -> Model:
    """Discretise and check a scene; raises SceneError with what to change."""
    try:
        sym = symmetry or resolve_symmetry(scene)
    except ValueError as e:
        raise SceneError(str(e)) from None
    if not mirror_allowed(scene, sym):  # an explicit model must fit the scene too
        raise SceneError(f"a {sym} model needs a scene mirror-symmetric about its planes: use 'full'")
    dx = scene.effective_dx
    const = scene_constants(scene)
    points = plate_points(scene.plate.span_shape, scene.plate.span_diameter, scene.layers,
                          dx, scene.family_reach, mirror_x=(sym == "quarter"), mirror_y=(sym != "full"))
    offs = make_offsets(dx, scene.horizon_factor_used, scene.numerics.volume_correction, scene.numerics.family)
    bonds = build_bonds(points, offs, const.micromodulus, scene.material.youngs_modulus,
                        scene.numerics.surface_correction)
    dt_c = stable_dt(points, bonds, scene.material.density)
    dt = check_time_step(scene, dt_c)
    n_steps = int(math.ceil(scene.cap_time / dt))
    return Model(scene, sym, points, bonds, const, dt_c, dt, n_steps, SHARE[sym])
