"""Canonical scenes, defined once and reused by tests, benchmarks and the HTTP API."""
from __future__ import annotations

from .scene import Numerics, Plate, Projectile, Scene, with_overrides

# name -> (numerics, plate) overrides of the paper's defaults (1 mm steel, 40 mm clamped disc)
_PRESETS: dict[str, Scene] = {
    # A small plate for tests: seconds per run once compiled.
    "tiny": Scene(plate=Plate(span_diameter=0.02),
                  numerics=Numerics(dx=0.5e-3, max_time=1e-3, snapshots=3, history_points=150),
                  preset="tiny"),
    # The paper's plate at 2 points through the thickness: quick studies.
    "coarse": Scene(numerics=Numerics(dx=0.5e-3), preset="coarse"),
    # 4 points through the thickness (86.6 k points, 7.4 M directed bonds on the full plate).
    "standard": Scene(numerics=Numerics(dx=0.25e-3), preset="standard"),
    # 5 points through the thickness.
    "fine": Scene(numerics=Numerics(dx=0.2e-3), preset="fine"),
}

PRESET_NAMES = tuple(_PRESETS)


def preset(name: str, nose: str | None = None, impact_velocity: float | None = None,
           **sections: dict) -> Scene:
    """The named preset, with optional nose, impact velocity (m/s) and section overrides."""
    if name not in _PRESETS:
        raise ValueError(f"preset '{name}' is unknown (allowed: {', '.join(PRESET_NAMES)})")
    proj = dict(sections.pop("projectile", None) or {})
    if nose is not None:
        proj["nose"] = nose
    if impact_velocity is not None:
        proj["impact_velocity"] = impact_velocity
    overrides = {k: v for k, v in sections.items() if v}
    if proj:
        overrides["projectile"] = proj
    return with_overrides(_PRESETS[name], overrides)


__all__ = ["preset", "PRESET_NAMES", "Projectile"]
