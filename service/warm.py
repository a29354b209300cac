"""`python -m service.warm`: run one very short tiny-plate simulation so that Numba compiles every
kernel once and writes its cache; worker processes started afterwards load the compiled code in
about a second instead of each compiling for ~10-30 s on 2 cores at the same time."""
from __future__ import annotations

import json
import sys
import time


def main() -> int:
    import signal

    from .lifeline import tie_from_env

    tie_from_env(signal.SIGKILL)  # nothing to clean up: end with the service, however it ends
    t0 = time.perf_counter()
    from engine import preset, simulate

    # 10 us of contact is enough to call every kernel (steps, contact, ledger, damage, snapshot)
    scene = preset("tiny", nose="conical", impact_velocity=150.0,
                   numerics={"max_time": 10e-6, "snapshots": 1, "history_points": 10})
    result = simulate(scene)
    print(json.dumps({"warm_s": round(time.perf_counter() - t0, 2), "n_steps": result.n_steps}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
