"""The state a run mutates, in a few named bundles the kernels take whole.

Each bundle is a NamedTuple of arrays and scalars: Numba compiles it as a struct passed by value
(the arrays inside are shared, not copied), so a kernel takes a handful of bundles instead of
dozens of positional arrays, and no caller counts positions. Layout (n dense lattice nodes;
slots = stencil bonds, see lattice.Bonds):

- Field: reference positions and the point state, (3, n) structure of arrays.
- Mirror: ghost nodes and the partners they mirror across a symmetry plane.
- Stencil: the half stencil of pairs, grouped in rows and blocks (lattice.Bonds), its geometry in
  the arithmetic precision T, and the block split over `parts` threads.
- BondState: per-slot weight and plastic stretch (stored in T or narrower), per-run states and
  the per-row dissipated energies, J.
- BondLaw: the scalars of the bond law and of a point.
- Body: the rigid projectile; its state is one float64 array indexed by the P_* constants.
- Scratch: work arrays of the contact step.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

# Projectile state (Body.state, one float64 array the kernels update in place):
P_Z = 0          # tip height, m (back face of the sheet at 0)
P_VZ = 1         # axial velocity, m/s (the flight direction is -z: negative while it flies in)
P_IMPULSE = 2    # accumulated axial contact impulse on the projectile (model share), N s
P_LOSS = 3       # contact dissipation (model share), J
P_T_FIRST = 4    # time of the first step with an axial contact impulse, s (-1: none yet)
P_T_LAST = 5     # time of the last such step, s (-1: none yet)
P_AXIS_X = 6     # impact point: axis offset from the plate centre, m
P_AXIS_Y = 7
P_TIME = 8       # simulated time, s
# Lateral motion (an oblique impact, Body.lateral > 0; 0 otherwise: the normal-impact path never
# touches these slots, so its arithmetic is unchanged).
P_VX = 9         # lateral velocity, m/s
P_VY = 10
P_IMPULSE_X = 11  # accumulated lateral contact impulse on the projectile (model share), N s
P_IMPULSE_Y = 12
# Impulse the clamp has given the sheet (model share), N s, as -m dt sum over the steps k >= 1 of the
# clamped points' summed acceleration a^k (the bond forces on them; the trapezoid's half weight on the
# latest step is added when read: ledger.momentum).
P_CLAMP_X = 13
P_CLAMP_Y = 14
P_CLAMP_Z = 15
PROJ_SIZE = 16


class Field(NamedTuple):
    x: np.ndarray        # (3, n) reference positions, m
    u: np.ndarray        # (3, n) displacement, m (float64)
    uc: np.ndarray       # (3, n) the displacement in the arithmetic precision T (u itself in float64)
    v: np.ndarray        # (3, n) velocity, m/s
    a: np.ndarray        # (3, n) acceleration, m/s^2, in T
    movable: np.ndarray  # (n,) bool: integrated (free material points)


class Mirror(NamedTuple):
    dst: np.ndarray      # (g,) ghost nodes
    src: np.ndarray      # (g,) the nodes they mirror
    flip: np.ndarray     # (g, 2) sign of u_x, u_y across the plane


class Stencil(NamedTuple):
    row_node: np.ndarray      # (rows,) first node of each row
    row_base: np.ndarray      # (rows,) first slot of each row
    row_len: np.ndarray       # (rows,) nodes in the row
    row_layer: np.ndarray     # (rows,) layer of the row (its offsets: layer_start)
    layer_k: np.ndarray       # offsets of each layer, concatenated
    layer_start: np.ndarray   # (layers + 1,)
    lin_off: np.ndarray       # (offsets,) linear node index step of each offset
    xi: np.ndarray            # (3, offsets) bond vectors, m, in T
    length: np.ndarray        # (offsets,) |xi|, m, in T
    inv_length: np.ndarray    # (offsets,) 1/|xi|, 1/m, in T
    block_start: np.ndarray   # (blocks + 1,) first row of each block
    color_start: np.ndarray   # (3,) first block of each colour
    kind: np.ndarray          # (n,) node kind (lattice FREE, CLAMP, GHOST, ...)
    ghosts_before: np.ndarray  # (n + 1,) mirror ghosts among nodes [0, j)
    parts: int                # thread count the blocks of one colour are split over


class BondState(NamedTuple):
    w: np.ndarray          # (slots,) pair weight c V_j x corrections, N/m^4 (0: no bond or broken)
    sp: np.ndarray         # (slots,) plastic stretch
    runs: np.ndarray       # (rows, max offsets per row) uint8 run state (lattice.run_states)
    e_plastic: np.ndarray  # (rows,) float64 energy dissipated in plastic flow, J
    e_broken: np.ndarray   # (rows,) float64 energy lost with broken bonds, J


class BondLaw(NamedTuple):
    yield_stretch: float   # s_y (a brittle bond: NEVER_YIELDS)
    break_stretch: float   # s_u or s0
    density: float         # kg/m^3
    volume: float          # volume of one point, m^3


class Body(NamedTuple):
    state: np.ndarray      # (PROJ_SIZE,) float64, indexed by P_*
    mass: float            # projectile mass carried by the model (its share), kg
    nose: int              # physics.nose code
    radius: float          # m
    tan_half: float        # tan of the cone half angle
    edge: float            # blunt nose edge radius, m
    # lateral components the projectile is free in (lateral_freedom): 0 none (normal impact: it flies
    # along z, as if guided), 1 x (an oblique half model: its y-impulse is cancelled by the mirror
    # images), 2 x and y (oblique, full model)
    lateral: int = 0


def lateral_freedom(obliquity_deg: float, symmetry: str) -> int:
    """Body.lateral for a scene's obliquity and the model that runs (quarter: refused by the scene)."""
    if obliquity_deg == 0.0:
        return 0
    return 2 if symmetry == "full" else 1


class Scratch(NamedTuple):
    candidates: np.ndarray  # (c,) int64 points the projectile can reach this chunk
    index: np.ndarray  # type: ignore[assignment]  # (>= c,) int64: candidates moved this step (the kernels
    #                    read it by this name; it hides tuple.index, which nothing calls)
    impulse: np.ndarray     # (3, >= c) their impulse, N s
    a_cand: np.ndarray      # (3, >= c) the candidates' accelerations before the step
    # (k,) int64 the clamped nodes whose bond forces make the clamp's reaction (P_CLAMP_*); empty: not
    # booked (the kernel tests and benches that drive the loop alone)
    clamp: np.ndarray = np.zeros(0, np.int64)


def body_state(thickness: float, impact_velocity: float, axis: tuple[float, float],
               obliquity_deg: float = 0.0) -> np.ndarray:
    """The projectile at the start of a run: tip on the top face, flying in along -z, tilted by
    obliquity_deg towards +x: velocity (V sin theta, 0, -V cos theta), V = impact_velocity."""
    s = np.zeros(PROJ_SIZE)
    s[P_Z] = thickness
    s[P_VZ] = -impact_velocity
    if obliquity_deg != 0.0:  # the normal impact keeps -V exactly (no cos(0) product)
        theta = np.radians(obliquity_deg)
        s[P_VZ] = -impact_velocity * np.cos(theta)
        s[P_VX] = impact_velocity * np.sin(theta)
    s[P_T_FIRST] = s[P_T_LAST] = -1.0
    s[P_AXIS_X], s[P_AXIS_Y] = axis
    return s
