"""Canonical scenes, defined once and reused by tests, benchmarks and the HTTP API."""
from __future__ import annotations

from .scene import Numerics, Plate, Projectile, Scene, with_overrides

# The model the presets share: the paper's plate, bonds and s_u = 0.03 at the horizon
# delta = 3.015 x 0.25 mm (the standard lattice's). Presets give delta absolutely, so a dx changed on
# one of them refines the lattice under the same model (m-convergence) instead of changing it.
DELTA = 3.015 * 0.25e-3  # m
# Where the lattice sits under the impact axis, in lattice spacings. A lattice mirror-symmetric about
# both planes through the axis can only follow a fracture path symmetric about both (hemispherical
# 100 m/s on 4 layers: drop 9.8 m/s against 13.1-13.9 on six shifted lattices; docs/convergence.md).
# REGISTRATION is the point of the cell farthest from every mirror line of the lattice (the incentre
# of its symmetry triangle): the reference runs there. HALF_REGISTRATION keeps one mirror plane,
# y = 0, so the standard preset runs half of the plate (13.1 m/s on that case, the same as a shifted
# full plate within the shifts' spread).
REGISTRATION = (2**0.5 / 4, 0.5 - 2**0.5 / 4)
HALF_REGISTRATION = (2**0.5 / 4, 0.0)

_PRESETS: dict[str, Scene] = {
    # A small plate for tests: seconds per run once compiled.
    "tiny": Scene(plate=Plate(span_diameter=0.02),
                  numerics=Numerics(dx=0.5e-3, max_time=1e-3, snapshots=3, history_points=150),
                  preset="tiny"),
    # The paper's plate at 2 points through the thickness, horizon 2 delta: quick looks (quarter model).
    "coarse": Scene(numerics=Numerics(dx=0.5e-3, horizon=2 * DELTA), preset="coarse"),
    # 4 points through the thickness on a lattice shifted along x (half model: 43.3 k points).
    "standard": Scene(numerics=Numerics(dx=0.25e-3, horizon=DELTA, registration=HALF_REGISTRATION),
                      preset="standard"),
    # 5 points through the thickness, delta = 3.77 dx, shifted lattice (the converged references are
    # the reference ladder's ensembles: docs/accuracy.md).
    "fine": Scene(numerics=Numerics(dx=0.2e-3, horizon=DELTA, registration=REGISTRATION), preset="fine"),
}

PRESET_NAMES = tuple(_PRESETS)


def preset(name: str, nose: str | None = None, impact_velocity: float | None = None,
           **sections: dict) -> Scene:
    """The named preset, with optional nose, impact velocity (m/s) and section overrides."""
    if name not in _PRESETS:
        raise ValueError(f"preset '{name}' is unknown (allowed: {', '.join(PRESET_NAMES)})")
    proj = dict(sections.pop("projectile", {}) or {})
    if nose is not None:
        proj["nose"] = nose
    if impact_velocity is not None:
        proj["impact_velocity"] = impact_velocity
    overrides = {k: v for k, v in sections.items() if v}
    if proj:
        overrides["projectile"] = proj
    return with_overrides(_PRESETS[name], overrides)


__all__ = ["preset", "PRESET_NAMES", "Projectile"]
