"""Bond law as a scalar Numba function: returns (elastic stretch carrying force, plastic stretch
increment, broken flag) for a bond of total stretch s and plastic stretch sp; the force density on
the bond is c * elastic stretch. Written with selects, not branches, so that the stencil kernel's
inner loop vectorises.

Both laws of the engine are this one function: `ductile` with the material's s_y and s_u, and the
brittle PMB bond (Silling & Askari 2005: linear to s0, then broken) as `ductile` with
s_y = NEVER_YIELDS and s_u = s0, so one kernel serves both without a branch.
"""
from __future__ import annotations

from numba import njit

NEVER_YIELDS = 1e300  # yield stretch that makes the ductile law purely elastic


@njit(inline="always", cache=True)
def ductile(s: float, sp: float, s_y: float, s_u: float):
    """Elastic-perfectly-plastic bond (the paper's modified bond): elastic while |s - sp| <= s_y,
    force held at c*s_y while the plastic stretch sp follows, broken once total stretch s >= s_u.
    Unloading is elastic from the permanent set sp. Yields in compression too (a known limit).
    Written as a clamp (min/max): the elastic stretch is s - sp held in [-s_y, s_y]. Returns the
    plastic increment d_sp = (s - sp) - s_e, exactly 0.0 while elastic, so the caller stores a new
    sp = s - s_e only where it is nonzero and an elastic bond keeps its sp bit for bit."""
    se0 = s - sp
    se = min(max(se0, -s_y), s_y)
    return se, se0 - se, s >= s_u
