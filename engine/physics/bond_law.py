"""Bond law as a scalar Numba function: returns (elastic stretch carrying force, new plastic
stretch, broken flag) for a bond of total stretch s and plastic stretch sp; the force density on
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
    Unloading is elastic from the permanent set sp. Yields in compression too (a known limit)."""
    se = s - sp
    sp_new = s - s_y if se > s_y else (s + s_y if se < -s_y else sp)
    se = s - sp_new
    return se, sp_new, s >= s_u
