"""Snapshots timed over the event: t = 0, first contact, evenly spaced until decided, the last
state, never more than numerics.snapshots + 1 held (what the service's memory check counts)."""
from __future__ import annotations

import numpy as np
import pytest

from engine.result import Snapshot
from engine.solver.snapshots import SnapshotSchedule


def fake(step: int) -> Snapshot:
    z = np.zeros((1, 3))
    return Snapshot(time=float(step), displacement=z, velocity=z, damage=np.zeros(1), reference=z)


def drive(budget: int, contact: int, end: int, expected_end: int, chunk: int = 1) -> list:
    """The time loop's calls, one chunk of `chunk` steps at a time (times = steps). Returns the
    stored times; checks the count held never passes budget + 1."""
    sched = SnapshotSchedule(budget)
    if budget:
        sched.begin(fake(0))
    step = 0
    while step < end:
        step = min(step + chunk, end)
        left = max(0, expected_end - step)
        if sched.wants(step, step >= contact, left):
            sched.offer(step, fake(step), left)
        held = sum(s is not None for s in (sched.start, sched.contact)) + len(sched.even)
        assert held <= budget + 1  # + 1: the snapshot just offered, before a thinning drops one
    return [s.time for s in sched.finish(fake(end))]


@pytest.mark.parametrize("budget", [2, 3, 6, 9])
@pytest.mark.parametrize("end_over_expected", [0.4, 0.8, 1.0, 1.3, 2.5, 7.0])
def test_start_contact_then_evenly_spaced_until_the_end(budget, end_over_expected):
    contact, expected = 100, 1100
    end = contact + int(end_over_expected * (expected - contact))
    times = drive(budget, contact, end, expected)
    assert times[0] == 0.0 and times[1] == contact and times[-1] == end
    assert len(times) <= budget + 1
    even = np.diff(times[1:-1])  # contact and the evenly spaced ones
    if len(even) > 1:
        assert np.ptp(even) == 0, times  # equal spacing (the chunk here is one step)
    slots = budget - 2
    if slots >= 2 and end_over_expected >= 1.0:  # the run outlasted its first spacing: thinned at most to half
        assert len(times) - 3 >= slots // 2, times


def test_spacing_from_the_expected_end():
    # 4 slots, 1000 steps from contact to the expected end: spacing 2 x 1000 // 9 = 222
    assert drive(6, 100, 800, 1100) == [0.0, 100.0, 322.0, 544.0, 766.0, 800.0]  # ends early: 3 of 4
    assert drive(6, 100, 1100, 1100) == [0.0, 100.0, 322.0, 544.0, 766.0, 988.0, 1100.0]  # as expected
    # late: no thinning yet, the last state closes the series
    assert drive(6, 100, 1209, 1100) == [0.0, 100.0, 322.0, 544.0, 766.0, 988.0, 1209.0]
    # later: all four stay until the next is due at the doubled spacing (444), contact + 3 x 444;
    # then every other goes
    assert drive(6, 100, 1431, 1100) == [0.0, 100.0, 322.0, 544.0, 766.0, 988.0, 1431.0]
    assert drive(6, 100, 1500, 1100) == [0.0, 100.0, 544.0, 988.0, 1432.0, 1500.0]


def test_budget_0_and_1_keep_the_last_state_and_t0():
    assert drive(0, 10, 500, 400) == [500.0]
    assert drive(1, 10, 500, 400) == [0.0, 500.0]
    assert drive(2, 10, 500, 400) == [0.0, 10.0, 500.0]


def test_chunks_coarser_than_the_spacing():
    times = drive(6, 100, 2000, 1100, chunk=150)
    assert times[:2] == [0.0, 150.0] and times[-1] == 2000.0 and len(times) <= 7
    assert times == sorted(times) and len(set(times)) == len(times)


def test_a_tiny_run_stores_t0_first_contact_and_the_decided_state(tiny_hemi_150):
    r = tiny_hemi_150
    times = [s.time for s in r.snapshots]
    assert len(times) == r.scene.numerics.snapshots + 1  # 3: t = 0, contact, one between; + the end
    assert times[0] == 0.0 and np.all(r.snapshots[0].damage == 0) and np.all(r.snapshots[0].displacement == 0)
    chunk = r.simulated_time / len(r.history) * 2  # history rows are one chunk apart (rows merge at most once)
    assert r.first_contact_time <= times[1] <= r.first_contact_time + chunk
    assert times[-1] == r.decided_time == r.simulated_time
    mid = times[2]
    assert 0.3 < (mid - times[1]) / (times[-1] - times[1]) < 0.7  # about halfway through the event
    assert r.snapshots[-1].velocity.shape == (r.n_points, 3) and np.abs(r.snapshots[-1].velocity).max() > 1.0
    np.testing.assert_array_equal(r.snapshots[-1].position, r.reference + r.snapshots[-1].displacement)
