"""Bond-based PD constants of a Material at a given horizon (SI units)."""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..scene import Material

DUCTILE, BRITTLE = 0, 1


@dataclass(frozen=True)
class BondConstants:
    law: int                # DUCTILE or BRITTLE
    micromodulus: float     # c, N/m^6
    yield_stretch: float    # s_y (ductile), -
    break_stretch: float    # s_u (ductile) or s0 (brittle), -
    bulk_modulus: float     # K, Pa


def bulk_modulus(m: Material) -> float:
    # K = E / (3 (1 - 2 nu))  (Silling & Askari 2005)
    return m.youngs_modulus / (3.0 * (1.0 - 2.0 * m.poisson_ratio))


def micromodulus(m: Material, delta: float) -> float:
    # c = 18 K / (pi delta^4)  (Silling & Askari 2005, 3-D)
    return 18.0 * bulk_modulus(m) / (math.pi * delta**4)


def brittle_critical_stretch(m: Material, delta: float) -> float:
    g0 = m.fracture_toughness**2 / m.youngs_modulus  # G0 = K_Ic^2 / E (plane strain-free LEFM)
    # s0 = sqrt(5 G0 / (9 K delta))  (Silling & Askari 2005, 3-D)
    return math.sqrt(5.0 * g0 / (9.0 * bulk_modulus(m) * delta))


def ductile_fracture_energy(m: Material, delta: float, ultimate_stretch: float) -> float:
    """Work to break every elastic-perfectly-plastic bond across a unit area, J/m^2."""
    # G = (18 K delta / 5) s_y (s_u - s_y/2): the PMB energy integral of Silling & Askari 2005 with
    # the bond work c s_y (s_u - s_y/2) |xi| of a bond held at c s_y from s_y to s_u
    return 18.0 * bulk_modulus(m) * delta / 5.0 * m.yield_stretch * (ultimate_stretch - 0.5 * m.yield_stretch)


def bond_constants(m: Material, delta: float, ultimate_stretch: float | None = None) -> BondConstants:
    """Constants at horizon delta; ultimate_stretch (ductile) defaults to the material's."""
    c = micromodulus(m, delta)
    if m.bond_law == "brittle":
        s0 = brittle_critical_stretch(m, delta)
        return BondConstants(BRITTLE, c, s0, s0, bulk_modulus(m))
    s_u = m.ultimate_stretch if ultimate_stretch is None else ultimate_stretch
    return BondConstants(DUCTILE, c, m.yield_stretch, s_u, bulk_modulus(m))
