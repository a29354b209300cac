"""What a scene will cost before it runs: points, steps to its expected end and to its cap, and a
wall-time range on this service's workers (POST /estimate, and the "estimate" of POST /jobs).

The wall time is steps x the cost of a step, and a step costs a fixed part (kernel calls, the
contact search's set-up: it dominates a tiny plate) plus a part per directed bond (it dominates a
standard one), cost(B) = STEP_S + BOND_STEP_S x B: bonds, not points, since a wider horizon or a
thicker sheet multiplies the bonds of each point. Each of this service's own finished runs
(Store.recent_runs) measures that cost at its own size; the runs nearest the new scene in bonds
are scaled to its size along cost(B) and give the range. Before any run has finished here the
benchmark figures alone give it, scaled by the worker's threads. A scene far beyond the presets is
flagged `large`: LARGE_POINTS times the points of the preset it starts from (a 0.5 m span on
`tiny`), or LARGE_WORK times the work (bonds x steps) of the largest preset. The lab page then asks before it
submits (the service still accepts it within its limits).
"""
from __future__ import annotations

import math
from functools import cache

from engine.physics.nose import nose_length
from engine.scene import estimated_bonds
from engine.solver.stop_rule import expected_duration

from .limits import accepted_time_step, model_points, setup_bytes, steps_to_cap

# the cost of a step on 2 threads: the standard full plate (86,640 points, 7,428,200 directed bonds)
# at 5.2-5.9 ms per step (docs/performance.md) gives the part per bond, 7e-8 s per point rounded up
# for the ledger and history a service run also does, over its 85.7 bonds per point; tiny (832
# points) at about 1 ms per step on a busy 2-core machine the fixed part. A scene's bonds are
# estimated (engine.scene.estimated_bonds, within 10 %): a finished run's are its own count
BOND_STEP_S = 7e-8 / 85.7
STEP_S = 3e-4
BENCH_SPREAD = (0.5, 3.0)     # the range around the benchmark figures: another machine, a busy one
MEASURED_SPREAD = (0.8, 1.5)  # around the measured costs: load changes, runs differ
NEAREST_RUNS = 5
LARGE_WORK = 4.0     # work (bonds x steps, all members) over this many times the largest preset's
LARGE_POINTS = 10.0  # points over this many times those of the preset the scene starts from


def _step_cost(bonds: float, threads: int) -> float:
    """The benchmark cost of one step of a model of that many directed bonds, s."""
    return STEP_S + BOND_STEP_S * 2 / max(1, threads) * bonds


def expected_steps(scene, dt: float) -> int:
    """Steps to the time a perforating run at the impact speed is expected to be decided (the
    engine's own first estimate, engine.solver.stop_rule.expected_duration)."""
    p = scene.projectile
    t = expected_duration(p.impact_velocity, nose_length(p.nose, 0.5 * p.diameter, p.cone_angle_deg),
                          scene.plate.thickness, scene.cap_time)
    return max(1, math.ceil(t / dt))


@cache
def preset_costs() -> dict:
    """preset -> (model points, work: bonds x expected steps) of its own scene."""
    from engine.presets import PRESET_NAMES, preset

    out = {}
    for name in PRESET_NAMES:
        sc = preset(name)
        out[name] = (model_points(sc), estimated_bonds(sc) * expected_steps(sc, accepted_time_step(sc)))
    return out


def _beyond(scene, points: int, work: int) -> tuple[float, str | None]:
    """(work against the largest preset's, the reason a scene is far beyond the presets or None)."""
    costs = preset_costs()
    largest = max(costs, key=lambda n: costs[n][1])
    ratio = work / costs[largest][1]
    if ratio > LARGE_WORK:
        return ratio, (f"{ratio:.0f} times the work of the largest preset ({largest}): bonds x steps {work:.3g}")
    own = costs.get(scene.preset)
    if own is not None and points > LARGE_POINTS * own[0]:
        return ratio, f"{points:,} points, {points / own[0]:.0f} times those of the {scene.preset} preset ({own[0]:,})"
    return ratio, None


def _per_step(runs: list, bonds: int, threads: int) -> tuple[float, float, str]:
    """(low, high) cost of one step of a model of `bonds` directed bonds, s, and where it comes from."""
    measured = []
    for r in runs:
        try:
            b, n, wall = int(r["n_bonds"]), int(r["n_steps"]), float(r["wall_time_s"])
        except (KeyError, TypeError, ValueError):
            continue
        if b > 0 and n > 0 and wall > 0:  # this run's cost of a step, moved to the new size along cost(B)
            measured.append((abs(math.log(b / bonds)), wall / n * _step_cost(bonds, threads) / _step_cost(b, threads)))
    if measured:
        near = [c for _, c in sorted(measured)[:NEAREST_RUNS]]
        return (min(near) * MEASURED_SPREAD[0], max(near) * MEASURED_SPREAD[1],
                f"measured on this service's {len(near)} finished run(s) nearest in size")
    base = _step_cost(bonds, threads)
    return (base * BENCH_SPREAD[0], base * BENCH_SPREAD[1],
            f"benchmark figures for {threads} thread(s): no run has finished on this service yet")


def estimate(scene, dt: float, members: int, runs: list, threads: int) -> dict:
    """The cost of a scene (each of `members` runs alike), SI units: points, bonds, steps, s, bytes."""
    points, bonds = model_points(scene), estimated_bonds(scene)
    steps, cap_steps = expected_steps(scene, dt), steps_to_cap(scene, dt)
    work = bonds * steps
    lo, hi, basis = _per_step(runs, bonds, threads)
    runs_total = max(1, members)
    ratio, why = _beyond(scene, points, work * runs_total)
    return {
        "points": points, "bonds": bonds, "setup_memory_bytes": setup_bytes(scene),
        "members": runs_total, "time_step": dt,
        "expected_end_time": steps * dt, "steps_to_expected_end": steps, "steps_to_cap": cap_steps,
        # members run one after another on one worker at worst: the range is for all of them
        "wall_time_s": {"low": lo * steps * runs_total, "high": hi * steps * runs_total},
        "wall_time_to_cap_s": hi * cap_steps * runs_total,
        "basis": basis,
        "work_vs_largest_preset": ratio,
        "large": why is not None,
        "large_reason": why,
    }
