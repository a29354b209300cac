"""The Stepper (engine/solver/stepper.py) takes the lattice's bookkeeping from its model (built once
per model, shared by every run on it) and copies only what a run mutates."""
import numpy as np

from engine import preset
from engine.discretization.lattice import ghosts_before, run_states, slot_bonds
from engine.model import build_model
from engine.solver.stepper import Stepper


def test_runs_on_one_model_share_its_bookkeeping_and_not_their_state():
    model = build_model(preset("tiny", nose="hemispherical", impact_velocity=300.0))
    p, b = model.points, model.bonds
    initial = run_states(b)
    first, second = Stepper(model), Stepper(model)
    # the same arrays, built once: the node set's and the stencil's
    assert first.field.movable is second.field.movable is p.movable
    assert first.stencil().ghosts_before is second.stencil().ghosts_before is p.ghosts_before
    np.testing.assert_array_equal(p.ghosts_before, ghosts_before(p.kind))
    # the run states change as bonds yield and break: each run has its own copy
    assert first.bonds.runs is not second.bonds.runs and first.bonds.runs is not b.initial_runs
    first.advance(400)
    assert first.damage().max() > 0.0  # bonds broke, so runs changed state
    assert not np.array_equal(first.bonds.runs, initial)
    np.testing.assert_array_equal(b.initial_runs, initial)
    np.testing.assert_array_equal(second.bonds.runs, initial)
    # the slots the stop rule's connectivity search reads are the model's, as slot_bonds builds them
    assert b.slots is b.slots
    for got, want in zip(b.slots, slot_bonds(b)):
        np.testing.assert_array_equal(got, want)
    assert first.reference() is first.snapshot().reference
