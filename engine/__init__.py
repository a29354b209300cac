"""pdimpact engine: bond-based peridynamic perforation of a thin sheet by a rigid projectile.

`simulate` (and with it Numba and the kernels) is imported on first use, so that a process that
only validates scenes (the web front of the service) stays light.
"""
__version__ = "0.3.0"

from .errors import Cancelled, SceneError, SimulationError  # noqa: E402
from .presets import PRESET_NAMES, preset  # noqa: E402
from .result import History, Result, Snapshot  # noqa: E402
from .scene import Material, Numerics, Plate, Projectile, Scene  # noqa: E402


def __getattr__(name: str):
    if name == "simulate":
        from .simulation import simulate

        return simulate
    if name == "simulate_ensemble":
        from .ensemble import simulate_ensemble

        return simulate_ensemble
    raise AttributeError(f"module 'engine' has no attribute {name!r}")


__all__ = ["simulate", "simulate_ensemble", "preset", "PRESET_NAMES", "Scene", "Plate", "Material", "Projectile", "Numerics",
           "Result", "History", "Snapshot", "SceneError", "SimulationError", "Cancelled", "__version__"]
