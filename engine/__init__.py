"""pdimpact engine: bond-based peridynamic perforation of a thin sheet by a rigid projectile.

`simulate(scene)` discretises and runs a scene; `run_model(model)` runs one built already
(engine.model.build_model). They (and with them Numba and the kernels) are imported on first use,
so that a process that only validates scenes (the web front of the service) stays light.
"""
from typing import TYPE_CHECKING

from .kernel_cache import configure as _configure_kernel_cache

_configure_kernel_cache()  # before any kernel is defined: the compiled cache is keyed by this source

from .errors import Cancelled, SceneError, SimulationError  # noqa: E402 (after the cache is configured)
from .presets import PRESET_NAMES, preset  # noqa: E402 (after the cache is configured)
from .result import History, Result, Snapshot  # noqa: E402 (after the cache is configured)
from .scene import Material, Numerics, Plate, Projectile, Scene  # noqa: E402 (after the cache is configured)
from .version import __version__  # noqa: E402 (after the cache is configured)

if TYPE_CHECKING:  # what __getattr__ returns, for the type checker
    from .ensemble import simulate_ensemble
    from .solver.timeloop import run_model, simulate


def __getattr__(name: str):
    if name == "simulate":
        from .solver.timeloop import simulate

        return simulate
    if name == "run_model":
        from .solver.timeloop import run_model

        return run_model
    if name == "simulate_ensemble":
        from .ensemble import simulate_ensemble

        return simulate_ensemble
    raise AttributeError(f"module 'engine' has no attribute {name!r}")


__all__ = ["simulate", "run_model", "simulate_ensemble", "preset", "PRESET_NAMES", "Scene", "Plate", "Material",
           "Projectile", "Numerics", "Result", "History", "Snapshot", "SceneError", "SimulationError", "Cancelled", "__version__"]
