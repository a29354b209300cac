"""Guards stop a run with an error naming the step, the time and what to change."""
import numpy as np
import pytest

from engine import SimulationError, preset, simulate
from engine.model import build_model
from engine.simulation import _guard, _State, ledger, max_speed


def test_energy_error_over_bound_stops_the_run():
    scene = preset("tiny", nose="hemispherical", impact_velocity=150.0, numerics={"max_energy_error": 1e-9})
    with pytest.raises(SimulationError, match=r"energy balance error .* at step \d+ \(t = .* us\).*dt_safety"):
        simulate(scene)


@pytest.fixture(scope="module")
def model():
    return build_model(preset("tiny", nose="conical", impact_velocity=100.0))


def test_non_finite_state_is_caught(model):
    st = _State(model)
    st.u[2, model.points.material[10]] = np.nan
    with pytest.raises(SimulationError, match=r"non-finite state at step 7 \(t = 1.50 us\)"):
        _guard(model, st, 7, 1.5e-6, ledger(model, st), max_speed(st))


def test_impossibly_fast_point_is_caught(model):
    st = _State(model)
    st.v[0, model.points.material[3]] = 0.3 * model.points.dx / model.dt  # over dx/(4 dt)
    with pytest.raises(SimulationError, match=r"moves at .* at step 12 .*dt_safety"):
        _guard(model, st, 12, 2e-6, ledger(model, st), max_speed(st))


def test_quiet_state_passes(model):
    st = _State(model)
    _guard(model, st, 0, 0.0, ledger(model, st), max_speed(st))  # raises on failure
    assert ledger(model, st)["balance_error"] == pytest.approx(0.0, abs=1e-15)
