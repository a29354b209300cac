"""The time loop calls should_stop and progress at least every ~0.5 s of wall time, however long a
chunk of steps is, and splitting a chunk into parts does not change any result bit. The polling is
tested on a fake clock; how long a poll really takes on a machine is a benchmark's business."""
from __future__ import annotations

import re

import numpy as np
import pytest

from engine import Cancelled, SceneError, preset, run_model, simulate
from engine.model import build_model, check_time_step, stable_dt_bound
from engine.physics.nose import nose_length
from engine.solver.stop_rule import expected_duration
from engine.solver.timeloop import POLL_S, Parts


class FakeRun:
    """Stands in for a Stepper: each step costs `cost(step)` seconds of a fake clock, so the
    polling mechanism is tested without reading the wall clock (a busy machine cannot break it)."""

    def __init__(self, cost):
        self.cost, self.now, self.steps, self.calls = cost, 0.0, 0, []

    def clock(self) -> float:
        return self.now

    def advance(self, k: int, opening: bool = True, closing: bool = True) -> int:
        self.calls.append((k, opening, closing))
        for _ in range(k):
            self.now += self.cost(self.steps)
            self.steps += 1
        return 0


def run_parts(cost, n: int, poll_s: float = POLL_S):
    run = FakeRun(cost)
    polls = []
    parts = Parts(run, poll_s, lambda: polls.append(run.now), clock=run.clock)
    parts.advance(n)
    return run, polls


def test_a_long_chunk_is_advanced_in_parts_polled_within_the_budget():
    run, polls = run_parts(lambda step: 1e-3, 5000)  # 5 s of steps in one chunk
    assert run.steps == 5000
    assert run.calls[0][0] == 1  # nothing measured yet: the first part is one step
    gaps = np.diff([0.0, *polls, run.now])
    assert gaps.max() <= POLL_S  # parts of half the budget at the measured rate
    assert len(polls) >= 5000 * 1e-3 / POLL_S  # and the chunk really was split that often
    # the parts add up to one chunk: it opens once and closes once
    assert [c[1] for c in run.calls] == [True] + [False] * (len(run.calls) - 1)
    assert [c[2] for c in run.calls] == [False] * (len(run.calls) - 1) + [True]


def test_a_step_that_slows_down_twofold_still_keeps_the_budget():
    # halfway the step doubles in cost (contact, yielding): parts sized at half the budget absorb it
    run, polls = run_parts(lambda step: 1e-3 if step < 2500 else 2e-3, 5000)
    assert np.diff([0.0, *polls, run.now]).max() <= POLL_S


def test_a_chunk_that_fits_the_budget_goes_in_one_call():
    run = FakeRun(lambda step: 1e-4)
    parts = Parts(run, POLL_S, lambda: None, clock=run.clock)
    parts.advance(10)  # the first chunk: one step, then the rest measured
    run.calls.clear()
    parts.advance(1000)  # 0.1 s at the measured rate
    assert run.calls == [(1000, True, True)]


def test_should_stop_reaches_into_a_chunk_of_a_real_run():
    """simulate wires the parts to should_stop: a cancel lands within the first chunk of steps."""
    scene = preset("tiny", nose="conical", impact_velocity=150.0, numerics={"history_points": 10})
    model = build_model(scene)
    p = scene.projectile
    chunk = int(expected_duration(p.impact_velocity, nose_length(p.nose, 0.5 * p.diameter, p.cone_angle_deg),
                                  scene.plate.thickness, scene.cap_time) / model.dt) // scene.numerics.history_points
    assert chunk > 50
    calls = []

    def should_stop():
        calls.append(1)
        return len(calls) > 3  # the check before the loop, then between parts

    # a 1 ms budget splits every chunk into parts of a few steps, on any machine
    with pytest.raises(Cancelled, match=r"cancelled at step (\d+)") as info:
        run_model(model, should_stop=should_stop, poll_s=1e-3)
    step = int(re.search(r"step (\d+)", str(info.value)).group(1))
    assert 0 < step < chunk, (step, chunk)


def test_callbacks_and_parts_leave_the_results_bit_identical():
    scene = preset("tiny", nose="conical", impact_velocity=150.0)
    plain = simulate(scene)
    polled = simulate(scene, should_stop=lambda: False, progress=lambda f, t: None)
    parts = simulate(scene, should_stop=lambda: False, poll_s=1e-4)  # every chunk in parts of a few steps
    for r in (polled, parts):
        assert r.residual_velocity == plain.residual_velocity
        assert r.n_steps == plain.n_steps and r.outcome == plain.outcome
        for k, v in plain.history.columns.items():
            assert np.array_equal(v, r.history[k]), k
        for a, b in zip(plain.snapshots, r.snapshots, strict=True):
            assert np.array_equal(a.displacement, b.displacement) and np.array_equal(a.damage, b.damage)


def test_time_step_range():
    scene = preset("tiny")
    bound = stable_dt_bound(scene)
    assert check_time_step(preset("tiny", numerics={"dt": 0.05 * bound}), bound) == 0.05 * bound
    for dt in (1e-15, 1e-300, 0.049 * bound):
        with pytest.raises(SceneError, match=r"numerics.dt .* below 0.05 x the stable bound .* use numerics.dt in \["):
            check_time_step(preset("tiny", numerics={"dt": dt}), bound)
    with pytest.raises(SceneError, match=r"numerics.dt_safety \(0.01\) is below 0.05"):
        check_time_step(preset("tiny", numerics={"dt_safety": 0.01}), bound)
