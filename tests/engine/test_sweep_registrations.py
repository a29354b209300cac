"""A sweep's ensemble points draw fresh lattice registrations at every speed (engine.sweep.
registration_start), so that V50's interval, which takes every shot as independent, holds: checked
on synthetic lattices whose perforation limit is a fixed function of the registration."""
import math

import numpy as np
from scipy import stats

from engine import preset
from engine.ballistics import v50_fit
from engine.ensemble import member_registrations
from engine.sweep import Plan

MU, S = 40.0, 2.0  # m/s: the population of lattices' limits, normal (about tiny's registration scatter)
SPEEDS = np.arange(34.0, 48.5, 1.0)  # a fine grid: 15 speeds x 4 members = 60 shots
SEEDS = 100
PHI = (1 + math.sqrt(5)) / 2


def coverage(regs: dict) -> int:
    """Seeds (each a different map of registration to limit) whose 95 % interval holds MU."""
    hits = 0
    for seed in range(SEEDS):
        c = (seed / PHI) % 1.0
        v, y = [], []
        for sp in SPEEDS:
            for rx, ry in regs[sp]:
                u = (2.0 * rx + 2.0 * PHI * ry + c) % 1.0  # this lattice's quantile among all registrations
                v.append(sp)
                y.append(sp > MU + S * stats.norm.ppf(min(max(u, 1e-9), 1.0 - 1e-9)))
        lo, hi = v50_fit(v, y)["interval"]
        hits += (lo is None or lo <= MU) and (hi is None or MU <= hi)
    return hits


def test_fresh_registrations_per_speed_keep_v50s_interval_at_its_level():
    plan = Plan(base=preset("tiny"), noses=["hemispherical"], speeds=list(SPEEDS), members=4)
    fresh = {v: [sc.numerics.registration for sc in plan.member_scenes("hemispherical", v)] for v in SPEEDS}
    assert len({r for rs in fresh.values() for r in rs}) == 4 * len(SPEEDS)  # no lattice used twice
    band = SEEDS * 0.95 - 3 * math.sqrt(SEEDS * 0.95 * 0.05)  # 3 sd under the nominal count
    hits = coverage(fresh)
    assert hits >= band, hits  # measured: 96 of 100
    # the same 4 lattices at every speed: 60 shots that are 4 draws; the interval is too narrow
    # (measured: 67 of 100), which is why a sweep does not reuse them
    assert coverage({v: member_registrations(4) for v in SPEEDS}) < band
