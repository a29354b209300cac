"""Nose shapes of the rigid projectile and the nearest point of their surface (for contact).

Coordinates are relative to the projectile axis (x, y) and its tip (h = height above the tip, m);
the projectile flies along -z with its body at h > 0. Each function returns
(inside, xs, ys, hs): whether (x, y, h) is inside the solid, and the nearest surface point.
Shank: a cylinder of the nose's radius above the nose, unbounded (only the nose region meets the
sheet in practice).
"""
from __future__ import annotations

import math

from numba import njit

HEMISPHERICAL, CONICAL, BLUNT = 0, 1, 2
NOSE_CODES = {"hemispherical": HEMISPHERICAL, "conical": CONICAL, "blunt": BLUNT}


@njit(inline="always", cache=True)
def _radial(x, y, r, r_new):
    # push (x, y) to radius r_new along its own direction (+x where it sits on the axis)
    if r < 1e-300:
        return r_new, 0.0
    f = r_new / r
    return x * f, y * f


@njit(cache=True)
def nearest_surface(nose: int, radius: float, tan_half: float, edge: float,
                    x: float, y: float, h: float):
    if h <= 0.0:
        return False, x, y, h
    r2 = x * x + y * y
    if r2 >= radius * radius:
        return False, x, y, h
    r = math.sqrt(r2)
    if nose == HEMISPHERICAL:
        hc = h - radius  # height above the sphere's centre
        if hc < 0.0:
            d2 = r2 + hc * hc
            if d2 >= radius * radius:
                return False, x, y, h
            d = math.sqrt(d2)
            if d < 1e-300:
                return True, 0.0, 0.0, 0.0
            f = radius / d  # radial projection onto the sphere
            return True, x * f, y * f, radius + hc * f
        xs, ys = _radial(x, y, r, radius)
        return True, xs, ys, h
    if nose == CONICAL:
        length = radius / tan_half
        if h < length and r >= h * tan_half:
            return False, x, y, h
        # foot of the perpendicular on the generatrix in the (r, h) half-plane, kept on the segment
        sa = tan_half / math.sqrt(1.0 + tan_half * tan_half)
        ca = 1.0 / math.sqrt(1.0 + tan_half * tan_half)
        t = min(r * sa + h * ca, radius / sa)
        rs, hs = t * sa, t * ca
        if h >= length and radius - r < math.hypot(rs - r, hs - h):
            rs, hs = radius, h  # in the shank: its side is nearer than the cone
        xs, ys = _radial(x, y, r, rs)
        return True, xs, ys, hs
    # BLUNT: flat face at h = 0 with an edge rounded to radius `edge`
    rc = radius - edge
    if edge > 0.0 and r > rc and h < edge:
        dr, dh = r - rc, h - edge
        d2 = dr * dr + dh * dh
        if d2 >= edge * edge:
            return False, x, y, h
        d = math.sqrt(d2)
        if d < 1e-300:
            return True, x, y, 0.0
        f = edge / d
        xs, ys = _radial(x, y, r, rc + dr * f)
        return True, xs, ys, edge + dh * f
    if h <= radius - r:
        return True, x, y, 0.0
    xs, ys = _radial(x, y, r, radius)
    return True, xs, ys, h


def nose_length(nose: str, radius: float, cone_angle_deg: float) -> float:
    """Axial length of the nose (tip to full diameter), m."""
    if nose == "hemispherical":
        return radius
    if nose == "conical":
        return radius / math.tan(math.radians(cone_angle_deg) / 2)
    return 0.0
