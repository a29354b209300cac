"""The two doors of the time loop (engine/solver/timeloop.py): simulate(scene) discretises and runs,
run_model(model) runs a model built already; the older simulate(scene, model=...) is the second
and refuses a model of another scene."""
import numpy as np
import pytest

from engine import preset, run_model, simulate
from engine.model import build_model


def test_run_model_gives_the_scene_s_run_bit_for_bit(tiny_hemi_150):
    scene = tiny_hemi_150.scene
    r = run_model(build_model(scene))
    assert r.scene == scene and r.symmetry == tiny_hemi_150.symmetry
    assert r.residual_velocity == tiny_hemi_150.residual_velocity and r.n_steps == tiny_hemi_150.n_steps
    for k in r.history.columns:
        np.testing.assert_array_equal(r.history[k], tiny_hemi_150.history[k], err_msg=k)
    assert r.summary().keys() == tiny_hemi_150.summary().keys()


def test_simulate_with_its_own_model_is_run_model_and_refuses_another_scene_s():
    scene = preset("tiny", nose="blunt", impact_velocity=60.0, numerics={"max_time": 2e-5})
    model = build_model(scene)
    a, b = simulate(scene, model=model), run_model(model)
    assert a.n_steps == b.n_steps > 0 and a.history["velocity"].tobytes() == b.history["velocity"].tobytes()
    other = preset("tiny", nose="blunt", impact_velocity=61.0, numerics={"max_time": 2e-5})
    with pytest.raises(ValueError, match="not this scene's"):
        simulate(other, model=model)
