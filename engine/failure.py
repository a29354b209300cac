"""How the sheet failed, from a run's final state: the `failure` block of every summary.

Read from the last state only (positions, velocities, the intact bonds), in one pass of connected
components over the intact-bond graph (solver.pieces) and one more over a ring of it:

- plug: the largest piece no longer joined to the clamp whose centre lies within the projectile's
  radius of the axis and that moves along the flight direction at least PLUG_SPEED_FRACTION of the
  projectile's speed, weighing at least PLUG_MIN_FRACTION of the sheet under the projectile's
  section. Its diameter is that of the disc of equal area to its footprint in the reference sheet.
- hole: the diameter of the clear opening, in the plane, of the sheet still joined to the clamp:
  twice the least distance from the axis of its points less one spacing (a point's material fills
  its cell), at most the free span; 0 when a point of it lies within one lattice spacing of the
  axis (the sheet is not open there).
- petals: pieces of a ring (PETAL_RINGS, in the reference sheet, fractions of the projectile's
  radius) of material joined to the clamp, separated by radial cracks, counted when the hole is
  open; the count most of the rings give (a ring at the hole's edge can be torn into more pieces,
  one near the axis can hold a crack that stops short of the others). A mirrored model holds only
  patterns symmetric about its planes: each piece is counted with its mirror images (a piece joined
  to its own image across a plane is one petal).
- bulge_depth: the largest displacement along the flight direction of material joined to the clamp
  outside the projectile's section (the dish around the hole; petals and the dent under the nose
  are not in it).
docs/ballistics.md gives what these mean and what the model does not resolve.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

MODES = ("plug", "petals", "plug+petals", "none")
# A plug moves with the projectile: at least half its speed along the flight direction (a plug is
# pushed ahead at about the projectile's speed; sheet left behind, fragments and petals at well under it).
PLUG_SPEED_FRACTION = 0.5
# ... and is a piece of the sheet, not a fragment: at least a tenth of the mass of the sheet under the
# projectile's section (the blunt nose's disc is all of it; the caps shed by pointed noses a few %).
PLUG_MIN_FRACTION = 0.1
# The rings where petals are counted (the count is the one most rings give): inner radii and width in
# projectile radii, in the reference sheet. Petals are the sheet under the section split by radial
# cracks and folded aside; the cracks run out from the axis and stop short of the radius at low
# speeds (tiny hemispherical 60 m/s: split inside half the radius, a whole ring beyond), so rings
# from a fifth of the radius out to it are read; nearer the axis a ring holds too few lattice columns.
PETAL_RINGS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
PETAL_RING_WIDTH = 0.25
# A ring is read only where at least half its points are still joined to the clamp: petals are the
# ring folded aside, while a plug takes the ring with it and leaves a torn rim (coarse blunt 120 m/s:
# the rim of the plug's hole read as 4 "petals" without this).
PETAL_RING_HELD = 0.5
# A petal holds at least this share of the ring's points (and two lattice columns' worth): smaller
# pieces are fragments still hanging on.
PETAL_MIN_FRACTION = 0.02
# A piece that covers every angular bin of the ring (bins RING_BIN_ARC lattice spacings long at the
# ring's inner radius, so that every bin holds lattice columns) is the ring itself: no radial crack.
RING_BIN_ARC = 2.0
COUNTED_ON = {"full": "full model", "half": "half model, mirrored across y = 0",
              "quarter": "quarter model, mirrored across x = 0 and y = 0"}


def _components(n: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix((np.ones(len(i), np.int8), (i, j)), shape=(n, n)).tocsr()
    return connected_components(g, directed=False)[1]


def failure_of(*, free: np.ndarray, solid: np.ndarray, x: np.ndarray, y: np.ndarray, v: np.ndarray, attached: np.ndarray,
               label: np.ndarray, slots: tuple, lin_off: np.ndarray, w: np.ndarray, ghost_dst: np.ndarray,
               ghost_src: np.ndarray, ghost_flip: np.ndarray, dx: float, axis: tuple[float, float], radius: float,
               projectile_speed: float, share: float, symmetry: str, density: float, thickness: float,
               layers: int, outcome: str, span: float) -> dict[str, Any]:
    """The failure block from arrays over the model's n dense lattice nodes: free (a free plate point) and solid (a plate point,
    free or clamped; not a ghost or an empty node) masks, reference x (3, n)
    and current y (3, n) positions (m), velocities v (3, n) (m/s), `attached`/`label` of
    solver.pieces, the stencil slots (lattice.slot_bonds) with their weights w (0: broken); span:
    the free span's diameter (disc) or side (square), m. A rebound's mode is `none` whatever
    cracked (the projectile did not go through)."""
    point_mass = density * dx**3  # kg
    rx, ry = x[0] - axis[0], x[1] - axis[1]
    r_ref = np.hypot(rx, ry)
    r_now = np.hypot(y[0] - axis[0], y[1] - axis[1])

    # plug: a detached piece ahead of the nose moving with the projectile
    loose = free & ~attached
    plug_mass, plug_diameter, plug_points = 0.0, 0.0, 0
    footprint_mass = math.pi * radius**2 * thickness * density  # kg, whole sheet under the section
    if projectile_speed > 0 and np.any(loose):
        ids, counts = np.unique(label[loose], return_counts=True)
        for lab in ids[np.argsort(-counts)]:
            sel = loose & (label == lab)
            cnt = int(np.count_nonzero(sel))
            mass = cnt * point_mass / share  # a piece on the mirror planes: its images with it (solver.pieces)
            if mass < PLUG_MIN_FRACTION * footprint_mass:
                break  # the rest are smaller still
            centre = math.hypot(float(np.mean(y[0, sel])) - axis[0], float(np.mean(y[1, sel])) - axis[1])
            speed = -float(np.mean(v[2, sel]))  # along the flight direction (-z)
            if centre <= radius and speed >= PLUG_SPEED_FRACTION * projectile_speed:
                plug_mass, plug_points = mass, cnt
                cols = np.unique(np.floor(x[:2, sel] / dx).astype(np.int64), axis=1).shape[1]  # lattice columns
                plug_diameter = 2.0 * math.sqrt(cols * dx * dx / share / math.pi)  # equal-area disc, m
                break

    # hole: the opening of the sheet still joined to the clamp, seen along the axis
    held = attached & solid
    nearest = float(np.min(r_now[held])) if np.any(held) else math.inf
    # a point's material fills its cell: the rim lies half a spacing nearer than the rim's points; the
    # clamp holds the sheet beyond the free span, so no hole is wider
    hole_diameter = 0.0 if nearest < dx else min(2.0 * nearest - dx, span)

    # bulge: the dish of the sheet joined to the clamp outside the section
    dish = held & free & (r_ref >= radius)
    bulge = max(0.0, float(np.max(x[2, dish] - y[2, dish]))) if np.any(dish) else 0.0

    petals, ring_pieces, ring_at = 0, 0, None
    if hole_diameter > 0.0:  # radial cracks counted on rings of the sheet under the section (PETAL_RINGS)
        rings: list[tuple[int, int, float]] = []  # (petals, pieces, inner radius) of each ring read
        zone = free & attached & (r_ref < (max(PETAL_RINGS) + PETAL_RING_WIDTH) * radius)
        edges = _edges(zone, slots, lin_off, w, ghost_dst, ghost_src, ghost_flip)  # one pass over the bonds
        for inner in PETAL_RINGS:
            band = free & (r_ref >= inner * radius) & (r_ref < (inner + PETAL_RING_WIDTH) * radius)
            ring = band & attached
            if np.count_nonzero(ring) < PETAL_RING_HELD * np.count_nonzero(band):
                continue  # most of it left (with a plug, as fragments): what is left is a rim, not petals
            count, pieces = _petals(ring, edges, rx, ry, share, layers, inner * radius, dx)
            if count > 0:
                rings.append((count, pieces, inner))
        if rings:  # the count most rings agree on (ties: the smaller)
            values = [c for c, _, _ in rings]
            petals = min(set(values), key=lambda c: (-values.count(c), c))
            _, ring_pieces, ring_at = next(t for t in rings if t[0] == petals)
    has_plug, has_petals = plug_mass > 0.0, petals >= 2 and outcome != "rebounded"
    mode = "plug+petals" if has_plug and has_petals else "plug" if has_plug else "petals" if has_petals else "none"
    return {
        "mode": mode, "plug_mass": plug_mass, "plug_diameter": plug_diameter, "petals": petals,
        "petals_counted_on": COUNTED_ON.get(symmetry, symmetry),
        "petals_mirrored": share < 1,
        "petal_ring_pieces": ring_pieces,
        "petal_ring": None if ring_at is None else [ring_at * radius, (ring_at + PETAL_RING_WIDTH) * radius],
        "hole_diameter": hole_diameter, "bulge_depth": bulge,
        "detached_points": int(np.count_nonzero(loose)), "plug_points": plug_points,
        "units": {"plug_mass": "kg", "plug_diameter": "m", "hole_diameter": "m", "bulge_depth": "m"},
    }


def _edges(zone: np.ndarray, slots: tuple, lin_off: np.ndarray, w: np.ndarray, ghost_dst: np.ndarray,
           ghost_src: np.ndarray, ghost_flip: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(i, j, planes): the intact bonds between nodes of `zone`, a bond to a mirror ghost taken to the
    ghost's partner, and for each the mirror planes (x = 0, y = 0) it crosses (a bond to a ghost joins
    a point to the mirror image of its partner: across that plane)."""
    n = len(zone)
    real = np.arange(n)
    real[ghost_dst] = ghost_src
    across = np.zeros((n, 2), bool)  # a ghost node: which mirror planes it lies across
    across[ghost_dst] = ghost_flip < 0
    node, k = slots
    intact = w != 0
    i0 = node[intact]
    j0 = i0 + lin_off[k[intact]]
    i, j = real[i0], real[j0]
    keep = zone[i] & zone[j]
    return i[keep], j[keep], across[i0[keep]] | across[j0[keep]]


def _petals(ring: np.ndarray, edges: tuple[np.ndarray, np.ndarray, np.ndarray], rx: np.ndarray, ry: np.ndarray,
            share: float, layers: int, r_inner: float, dx: float) -> tuple[int, int]:
    """(petals on the whole plate, pieces of the ring in the model) of the ring's points, split by
    broken bonds (edges: _edges over a zone holding the ring); each piece counted with its mirror
    images in a mirrored model."""
    n = len(ring)
    if not np.any(ring):
        return 0, 0
    i_all, j_all, planes_all = edges
    keep = ring[i_all] & ring[j_all]
    i, j, planes = i_all[keep], j_all[keep], planes_all[keep]
    lab = _components(n, i, j)
    labels, counts = np.unique(lab[ring], return_counts=True)
    total = int(np.count_nonzero(ring))
    min_size = max(2 * layers, int(math.ceil(PETAL_MIN_FRACTION * total)))
    theta = np.arctan2(ry, rx)
    sector = 2 * math.pi * share
    petals = pieces = 0
    for lab_k, cnt in zip(labels, counts):
        if cnt < min_size:
            continue
        pieces += 1
        mine = lab[i] == lab_k
        straddles = planes[mine].any(axis=0) if np.any(mine) else np.zeros(2, bool)
        n_planes = int(straddles.sum())  # mirror planes this piece is joined to its own image across
        # the ring itself (no radial crack through it): it covers every angular bin of the model's sector
        sel = ring & (lab == lab_k)
        ang = np.mod(theta[sel], 2 * math.pi) if share == 1 else np.abs(theta[sel])
        n_bins = max(3, int(sector * r_inner / (RING_BIN_ARC * dx)))
        bins = np.unique(np.minimum((ang / sector * n_bins).astype(np.int64), n_bins - 1))
        if len(bins) == n_bins and n_planes == round(math.log2(1.0 / share)):
            return 0, pieces
        petals += int(round(1.0 / share)) >> n_planes  # its mirror images: 4, 2 or 1 in a quarter model
    return petals, pieces


def unknown_block() -> dict[str, Any]:
    """The block where the final state was not read (a Result rebuilt without it): nothing stated."""
    return {"mode": None, "plug_mass": None, "plug_diameter": None, "petals": None, "petals_counted_on": None,
            "petals_mirrored": None, "petal_ring_pieces": None, "petal_ring": None, "hole_diameter": None, "bulge_depth": None,
            "detached_points": None, "plug_points": None,
            "units": {"plug_mass": "kg", "plug_diameter": "m", "hole_diameter": "m", "bulge_depth": "m"}}


def aggregate_failure(summaries: list[dict]) -> dict[str, Any]:
    """An ensemble's failure block from its members' (engine.ensemble.aggregate): the most common
    mode (ties: the first in MODES), the members' means of the numbers, and every member's block."""
    blocks = [s.get("failure") for s in summaries]
    known = [b for b in blocks if b and b.get("mode") is not None]
    if not known:
        return {**unknown_block(), "members": blocks}
    modes = [b["mode"] for b in known]
    mode = max(MODES, key=lambda md: (modes.count(md), -MODES.index(md)))

    def mean(key: str) -> float:
        return float(np.mean([b[key] for b in known]))

    return {**known[0], "mode": mode, "modes": modes, "plug_mass": mean("plug_mass"),
            "plug_diameter": mean("plug_diameter"), "petals": int(round(mean("petals"))),
            "hole_diameter": mean("hole_diameter"), "bulge_depth": mean("bulge_depth"),
            "detached_points": None, "plug_points": None, "petal_ring_pieces": None, "petal_ring": None,
            "averaged_over": len(known), "members": blocks}
