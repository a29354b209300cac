"""Slow (not in CI; `pytest -m slow`): a preset's stated uncertainty covers its distance from the
reference lattice on a paper case. Minutes per case on 2 cores; the full study is
`pdimpact bench --accuracy` (docs/accuracy.md)."""
import math

import pytest

from engine import preset, simulate


@pytest.mark.slow
@pytest.mark.parametrize("nose", ["hemispherical", "conical"])
def test_the_standard_uncertainty_covers_its_distance_from_the_fine_preset(nose):
    std = simulate(preset("standard", nose=nose, impact_velocity=100.0))
    ref = simulate(preset("fine", nose=nose, impact_velocity=100.0))
    assert std.decided and ref.decided and std.outcome == ref.outcome == "perforated"
    u_std, u_ref = std.summary()["residual_velocity_uncertainty"], ref.summary()["residual_velocity_uncertainty"]
    assert u_std is not None and u_ref is not None
    # each uncertainty is a 1-sigma-like bound on its own error against the converged answer; the
    # two errors are independent lattices, so their difference is bounded by the quadrature sum
    # at two sigma
    assert abs(std.velocity_drop - ref.velocity_drop) <= 2 * math.hypot(u_std, u_ref)
