"""Progress against the expected end: the reported fraction never decreases, reaches 1.0 once at
the end, and is well on its way before that on runs that decide long before their cap (the CLI's
line: tests/cli/test_progress_line.py)."""
from __future__ import annotations

import numpy as np
import pytest

from engine import preset, simulate


class Recorder:
    """A progress callback that also hears how the run ended (the optional `finished`)."""

    def __init__(self):
        self.calls, self.ends = [], []

    def __call__(self, fraction: float, sim_time: float) -> None:
        self.calls.append((fraction, sim_time))

    def finished(self, outcome: str, decided_time, sim_time: float) -> None:
        self.ends.append((outcome, decided_time, sim_time))


@pytest.mark.parametrize("nose,v", [("blunt", 15.0), ("hemispherical", 150.0)])
def test_fraction_rises_steadily_to_one(nose, v):
    # blunt at 15 m/s rebounds after ~70 us of a 1 ms cap (it used to sit at ~0.07 and jump to 1);
    # the hemisphere at 150 m/s perforates
    rec = Recorder()
    r = simulate(preset("tiny", nose=nose, impact_velocity=v), progress=rec)
    f = np.array([c[0] for c in rec.calls])
    t = np.array([c[1] for c in rec.calls])
    assert r.decided and r.simulated_time < 0.2 * r.scene.cap_time
    assert np.all(np.diff(f) >= 0.0) and np.all(np.diff(t) >= 0.0)
    assert f[-1] == 1.0 and np.count_nonzero(f == 1.0) == 1 and t[-1] == r.simulated_time
    assert f[-2] >= 0.5, f[-10:]
    assert f[len(f) // 2] > 0.1  # not flat at zero for the first half either
    assert rec.ends == [(r.outcome, r.decided_time, r.simulated_time)]
