"""pdimpact engine: bond-based peridynamic perforation of a thin sheet by a rigid projectile.

`simulate` (and with it Numba and the kernels) is imported on first use, so that a process that
only validates scenes (the web front of the service) stays light.
"""
from .version import __version__  # noqa: I001  (first: the modules below read it)
from .errors import Cancelled, SceneError, SimulationError
from .presets import PRESET_NAMES, preset
from .result import History, Result, Snapshot
from .scene import Material, Numerics, Plate, Projectile, Scene


def __getattr__(name: str):
    if name == "simulate":
        from .solver.timeloop import simulate

        return simulate
    if name == "simulate_ensemble":
        from .ensemble import simulate_ensemble

        return simulate_ensemble
    raise AttributeError(f"module 'engine' has no attribute {name!r}")


__all__ = ["simulate", "simulate_ensemble", "preset", "PRESET_NAMES", "Scene", "Plate", "Material", "Projectile", "Numerics",
           "Result", "History", "Snapshot", "SceneError", "SimulationError", "Cancelled", "__version__"]
