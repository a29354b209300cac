"""Bond laws as scalar Numba functions, one per law (as LAMMPS keeps one pair style per law).

Each returns (elastic stretch carrying force, new plastic stretch, broken flag) for a bond of total
stretch s and plastic stretch sp. Force density on the bond is c * elastic stretch.
"""
from __future__ import annotations

from numba import njit


@njit(inline="always", cache=True)
def ductile(s: float, sp: float, s_y: float, s_u: float):
    """Elastic-perfectly-plastic bond (the paper's modified bond): elastic up to |s - sp| = s_y,
    force held at c*s_y while the plastic stretch sp follows, broken once total stretch s >= s_u.
    Unloading is elastic from the permanent set sp. Yields in compression too (a known limit)."""
    if s >= s_u:
        se = s - sp
        if se > s_y:
            se = s_y
        return se, sp, True
    se = s - sp
    if se > s_y:
        sp = s - s_y
        se = s_y
    elif se < -s_y:
        sp = s + s_y
        se = -s_y
    return se, sp, False


@njit(inline="always", cache=True)
def brittle(s: float, sp: float, s0: float, unused: float):
    """Prototype microelastic brittle (PMB) bond: linear to s0, then broken (Silling & Askari 2005)."""
    return s, sp, s >= s0
