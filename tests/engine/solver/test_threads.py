"""The engine's thread choice: explicit counts honoured, small models on one thread, larger ones
measured; a run's result does not depend on the count (no timing here: speed is in the bench)."""
import numba
import numpy as np
import pytest

from engine import preset, simulate
from engine.solver import threads as T


@pytest.fixture(autouse=True)
def _keep_count():
    before = numba.get_num_threads()
    yield
    numba.set_num_threads(before)


def feed(choice, walls, chunks=12):
    """Runs chunks of 10 steps whose wall time per thread count comes from walls (count -> s)."""
    seen = []
    for _ in range(chunks):
        n = choice.count()
        seen.append(n)
        choice.observe(10, walls[n])
    return seen


def test_an_explicit_count_is_kept():
    c = T.ThreadChoice(2, 10, most=2)
    assert feed(c, {1: 1.0, 2: 9.0}) == [min(2, numba.config.NUMBA_NUM_THREADS)] * 12


def test_a_small_model_runs_one_thread_beside_other_work():
    c = T.ThreadChoice(None, T.AUTO_MIN_BONDS - 1, most=2, free=lambda: False)
    assert feed(c, {1: 9.0, 2: 1.0}) == [1] * 12


def test_a_small_model_takes_free_cores_and_gives_them_up_when_work_arrives():
    busy = [False]
    c = T.ThreadChoice(None, T.AUTO_MIN_BONDS - 1, most=2, free=lambda: not busy[0])
    assert c.count() == 2  # nothing else runnable at the start: the whole pool
    c.observe(10, 0.5 * T.RECHECK_S)
    busy[0] = True  # other work starts: the next look at the run queue sees it
    assert c.count() == 2  # not looked at yet (RECHECK_S of wall time has not passed)
    c.observe(10, 0.6 * T.RECHECK_S)
    assert c.count() == 1 and c.switches == 1


def test_the_run_queue_is_read_from_loadavg(tmp_path):
    f = tmp_path / "loadavg"
    f.write_text("0.52 0.58 0.59 1/467 12345\n")
    assert T.others_running(str(f)) == 0  # only this thread runs
    f.write_text("2.10 1.90 1.70 3/470 12346\n")
    assert T.others_running(str(f)) == 2  # two busy loops beside it
    f.write_text("garbage\n")
    assert T.others_running(str(f)) is None  # unknown: free_machine says no (one thread)
    assert T.others_running(str(tmp_path / "missing")) is None


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs a pool of 2 threads")
@pytest.mark.parametrize("walls, keep", [({1: 1.0, 2: 0.6}, 2), ({1: 1.0, 2: 1.5}, 1), ({1: 1.0, 2: 0.97}, 1)])
def test_a_large_model_keeps_the_faster_count(walls, keep):
    c = T.ThreadChoice(None, T.AUTO_MIN_BONDS, most=2)
    seen = feed(c, walls, 4 + int(T.RECHECK_S / walls[keep]) - 1)  # all before the recheck
    assert seen[:4] == [2, 1, 2, 1] and set(seen[4:]) == {keep}
    # the choice is checked again once RECHECK_S of wall time has passed: the other count once
    # more, then the current one
    c2 = T.ThreadChoice(None, T.AUTO_MIN_BONDS, most=2)
    seen = []
    for _ in range(4 + int(T.RECHECK_S / walls[keep]) + 3):
        n = c2.count()
        seen.append(n)
        c2.observe(10, walls[n])
    assert (3 - keep) in seen[4:] and c2.current == keep


def test_simulate_leaves_the_thread_count_as_found():
    before = numba.get_num_threads()
    simulate(preset("tiny", nose="hemispherical", impact_velocity=150.0, numerics={"max_time": 2e-6, "threads": 1}))
    assert numba.get_num_threads() == before


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs a pool of 2 threads")
def test_the_result_does_not_depend_on_the_thread_count(tiny_hemi_150):
    two = simulate(preset("tiny", nose="hemispherical", impact_velocity=150.0, numerics={"threads": 2}))
    assert two.residual_velocity == tiny_hemi_150.residual_velocity and two.n_steps == tiny_hemi_150.n_steps
    for k in two.history.columns:
        assert np.array_equal(two.history[k], tiny_hemi_150.history[k]), k
