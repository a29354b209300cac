"""pdimpact engine: bond-based peridynamic perforation of a thin sheet by a rigid projectile."""
__version__ = "0.1.0"

from .errors import Cancelled, SceneError, SimulationError  # noqa: E402
from .presets import PRESET_NAMES, preset  # noqa: E402
from .result import History, Result, Snapshot  # noqa: E402
from .scene import Material, Numerics, Plate, Projectile, Scene  # noqa: E402
from .simulate import simulate  # noqa: E402

__all__ = ["simulate", "preset", "PRESET_NAMES", "Scene", "Plate", "Material", "Projectile", "Numerics",
           "Result", "History", "Snapshot", "SceneError", "SimulationError", "Cancelled", "__version__"]
