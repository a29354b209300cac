"""The warm-up: one very short tiny-plate simulation, so that Numba compiles (or loads from its
cache) every kernel once before the first job. Worker processes started afterwards load the
compiled code in about a second instead of each compiling for ~10-30 s on 2 cores at the same time.

`python -m service.execution.warm` runs it in a fresh interpreter (the local executor, the
container image); a Dask worker's plugin calls warm_up() in a thread (service.execution.dask_worker).
"""
from __future__ import annotations

import json
import sys
import time


def warm_scene():
    """10 us of contact is enough to call every kernel (steps, contact, ledger, damage, snapshot)."""
    from engine import preset

    return preset("tiny", nose="conical", impact_velocity=150.0,
                  numerics={"max_time": 10e-6, "snapshots": 1, "history_points": 10})


def warm_up() -> tuple[float, int]:
    """Run the warm-up scene; returns (wall time s, steps)."""
    t0 = time.perf_counter()
    from engine import simulate

    result = simulate(warm_scene())
    return time.perf_counter() - t0, result.n_steps


def main() -> int:
    import signal

    from ..lifeline import tie_from_env

    tie_from_env(signal.SIGKILL)  # nothing to clean up: end with the service, however it ends
    wall, steps = warm_up()
    print(json.dumps({"warm_s": round(wall, 2), "n_steps": steps}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
