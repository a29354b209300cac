"""The service's limits on a scene, and what a scene will need: the model's points, the time step
it runs with, the steps to its cap, the snapshots' memory and the result file's bytes.

The configurable limits (points, simulated time, steps, snapshot memory) make every accepted job
end in bounded time and memory. The time step is checked on a small patch of the lattice
(engine.model.stable_dt_bound, exact and a few milliseconds); nothing here runs a simulation.
"""
from __future__ import annotations

import math
import re

from engine.scene import SETUP_BYTES_PER_BOND, SHARE, Scene, estimated_bonds, estimated_points, resolve_symmetry

from .scene_request import SceneRejected


def model_points(scene: Scene) -> int:
    """Points of the model that will run: its share of the plate (a quarter, a half or all of it)."""
    return int(estimated_points(scene) * SHARE[resolve_symmetry(scene)])


# bytes a snapshot holds per material point: position and displacement (3 float64 each), damage (float64)
SNAPSHOT_POINT_BYTES = 7 * 8

_FIELD_AT_START = re.compile(r"^((?:numerics|projectile)\.[a-z_]+)\b")


def accepted_time_step(scene: Scene) -> float:
    """The time step the scene will run with, s. Refuses a numerics.dt outside [0.05, 1] x the
    stable bound (or a step the projectile would jump) before the job is queued, with the engine's
    own message; the allowed range is in the error item."""
    from engine import SceneError
    from engine.model import check_time_step, dt_range, stable_dt_bound

    bound = stable_dt_bound(scene)
    try:
        return check_time_step(scene, bound)
    except SceneError as e:
        m = _FIELD_AT_START.match(str(e))
        field = m.group(1) if m else None
        item = {"field": field, "message": str(e)}
        if field == "numerics.dt":
            lo, hi = dt_range(bound)
            item["allowed"] = {"ge": lo, "le": hi}
        elif field == "numerics.dt_safety":
            item["allowed"] = {"ge": dt_range(1.0)[0], "le": 1.0}
        raise SceneRejected(str(e), [item]) from None


def _too_large(msg: str, field: str, allowed: dict, limit: dict) -> SceneRejected:
    return SceneRejected(msg, [{"field": field, "message": msg, "allowed": allowed}],
                         title="Scene too large", limit=limit)


def setup_bytes(scene: Scene) -> int:
    """Memory a worker needs to set the scene's model up, bytes (its peak: the bonds dominate)."""
    return estimated_bonds(scene) * SETUP_BYTES_PER_BOND


def check_limits(scene: Scene, max_points: int, max_end_time: float, max_bonds: int) -> None:
    """Refuse scenes over the service's configured size; the message names the limit."""
    n = model_points(scene)
    if n > max_points:
        msg = (f"numerics.dx ({scene.numerics.dx} m) gives a model of about {n:,} points, over this "
               f"service's limit of {max_points:,}: use a larger numerics.dx or a smaller plate.span_diameter")
        raise _too_large(msg, "numerics.dx", {"max_points": max_points}, {"max_points": max_points, "points": n})
    nb = estimated_bonds(scene)
    if nb > max_bonds:
        num = scene.numerics
        field = "numerics.horizon" if num.horizon is not None else "numerics.horizon_factor"
        msg = (f"{field} ({num.horizon if num.horizon is not None else num.horizon_factor}"
               f"{' m' if num.horizon is not None else ''}) with numerics.dx ({num.dx} m) and plate.thickness "
               f"({scene.plate.thickness} m) gives a model of about {nb:,} bonds (about "
               f"{setup_bytes(scene) / 1e9:.1f} GB of memory to set up), over this service's limit of "
               f"{max_bonds:,}: use a smaller {field}, a larger numerics.dx or a smaller plate.span_diameter")
        raise _too_large(msg, field, {"max_bonds": max_bonds}, {"max_bonds": max_bonds, "bonds": nb})
    t = scene.cap_time
    if t > max_end_time:
        name = "numerics.end_time" if scene.numerics.end_time is not None else "numerics.max_time"
        msg = f"{name} ({t} s) is over this service's limit of {max_end_time} s"
        raise _too_large(msg, name, {"le": max_end_time}, {"max_end_time": max_end_time})


def steps_to_cap(scene: Scene, dt: float) -> int:
    """Time steps to the cap: the most a run of the scene takes."""
    return math.ceil(scene.cap_time / dt)


def snapshot_bytes(scene: Scene) -> int:
    """Memory the damage snapshots of a run hold, bytes: numerics.snapshots and the final one, each
    with every material point of the model."""
    return (scene.numerics.snapshots + 1) * model_points(scene) * SNAPSHOT_POINT_BYTES


def check_run_limits(scene: Scene, dt: float, max_steps: int, max_snapshot_bytes: int) -> None:
    """Refuse runs over the service's step count or snapshot memory (dt: the time step the scene
    runs with, accepted_time_step); together with check_limits every accepted job ends in bounded
    time and memory."""
    steps = steps_to_cap(scene, dt)
    if steps > max_steps:
        cap = "numerics.end_time" if scene.numerics.end_time is not None else "numerics.max_time"
        field = "numerics.dt" if scene.numerics.dt is not None else "numerics.dt_safety"
        msg = (f"{cap} ({scene.cap_time} s) at a time step of {dt:.4g} s is {steps:,} steps, over this service's "
               f"limit of {max_steps:,}: use a larger {field}, a shorter {cap} or a larger numerics.dx")
        raise _too_large(msg, field, {"max_steps": max_steps}, {"max_steps": max_steps, "steps": steps})
    b = snapshot_bytes(scene)
    if b > max_snapshot_bytes:
        n = model_points(scene)
        most = max(0, max_snapshot_bytes // (n * SNAPSHOT_POINT_BYTES) - 1)
        msg = (f"numerics.snapshots ({scene.numerics.snapshots}, and a final one) of about {n:,} points hold "
               f"{b / 2**20:,.0f} MiB, over this service's limit of {max_snapshot_bytes / 2**20:,.0f} MiB: use at "
               f"most {most} snapshots, a larger numerics.dx or a smaller plate.span_diameter")
        raise _too_large(msg, "numerics.snapshots", {"le": most},
                         {"max_snapshot_bytes": max_snapshot_bytes, "snapshot_bytes": b})


# bytes the result file takes per point and snapshot before compression, as engine.io.hdf5.raw_bytes
# counts them (position, displacement, velocity: 3 float64 each; damage: float64)
RESULT_POINT_BYTES = 3 * 8 * 3 + 8


def result_bytes(scene: Scene) -> int:
    """The most the job's HDF5 file needs while it is written, bytes, from the scene alone: the
    bound engine.io.hdf5.write_result checks before it writes (snapshots of the model and, mirrored
    from a quarter or half model, of the whole plate; the points' static arrays; 1 MiB of headers),
    plus the history columns. Workers claim a job only when this fits the data folder."""
    n, plate_n = model_points(scene), estimated_points(scene)
    copies = 0 if resolve_symmetry(scene) == "full" else 1  # a full model's plate is links
    k = scene.numerics.snapshots + 1
    history = (scene.numerics.history_points + 1) * 16 * 8
    return (n + copies * plate_n) * RESULT_POINT_BYTES * k + (plate_n + n) * 48 + history + 2**20


def check_impact(scene: Scene) -> None:
    """Refuse, before the job is queued, an impact too slow for the lattice to resolve (the engine's
    check and message, engine.model.check_impact), with its allowed range in the error item."""
    from engine import SceneError
    from engine.model import check_impact as engine_check
    from engine.model import lowest_impact_velocity

    try:
        engine_check(scene)
    except SceneError as e:
        raise SceneRejected(str(e), [{"field": "impact_velocity", "message": str(e),
                                      "allowed": {"ge": lowest_impact_velocity(scene), "le": 1500.0}}]) from None
