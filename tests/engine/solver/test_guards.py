"""Guards stop a run with an error naming the step, the time and what to change."""
import numpy as np
import pytest

from engine import SimulationError, preset, simulate
from engine.model import build_model
from engine.solver.stepper import Stepper


def test_energy_error_over_bound_stops_the_run():
    scene = preset("tiny", nose="hemispherical", impact_velocity=150.0,
                   numerics={"max_energy_error": 1e-9, "dt_safety": 0.7})
    # the message names the dt_safety that ran, so a user knows where to go from
    with pytest.raises(SimulationError, match=r"energy balance error .* at step \d+ \(t = .* us\).*dt_safety \(now 0.7;"):
        simulate(scene)


@pytest.fixture(scope="module")
def model():
    return build_model(preset("tiny", nose="conical", impact_velocity=100.0))


@pytest.mark.parametrize("where", ["u", "v"])
def test_non_finite_state_is_caught(model, where):
    run = Stepper(model)
    run.steps = 7
    getattr(run.field, where)[2, model.points.material[10]] = np.nan
    t = f"{7 * model.dt * 1e6:.2f}"
    with pytest.raises(SimulationError, match=rf"non-finite state at step 7 \(t = {t} us\)"):
        run.check(run.ledger())


def test_impossibly_fast_point_is_caught(model):
    run = Stepper(model)
    run.steps = 12
    run.field.v[0, model.points.material[3]] = 0.3 * model.points.dx / model.dt  # over dx/(4 dt)
    with pytest.raises(SimulationError, match=r"moves at .* at step 12 .*dt_safety"):
        run.check(run.ledger())


def test_quiet_state_passes(model):
    run = Stepper(model)
    run.check(run.ledger())  # raises on failure
    assert run.ledger()["balance_error"] == pytest.approx(0.0, abs=1e-15)
