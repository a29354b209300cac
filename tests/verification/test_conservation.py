"""Conservation: momentum of a free body, energy of a slow elastic impact."""
import numpy as np
import pytest
from blocks import make_block

from engine import preset, simulate


def test_free_block_keeps_momentum_and_energy():
    b = make_block(12, 10, 4)
    rng = np.random.default_rng(1)
    mat = b.points.material
    b.v[:, mat] = rng.normal(scale=0.5, size=(3, len(mat)))
    b.v[0, mat] += 3.0  # plus a drift
    p0 = b.momentum()
    m = b.rho * b.points.volume

    def energy():
        return 0.5 * m * np.sum(b.v**2) + np.sum(b.elastic_density()) * b.points.volume

    e0 = energy()
    b.step(300)
    # pairwise equal and opposite forces: momentum exact to round-off (1e-12 of the drift momentum)
    assert np.allclose(b.momentum(), p0, rtol=0, atol=1e-12 * np.abs(p0).max())
    # velocity Verlet is symplectic: energy oscillates but does not drift (0.5 % bound)
    assert energy() == pytest.approx(e0, rel=5e-3)


@pytest.fixture(scope="module")
def elastic_bounce():
    # a slow impact on a sheet that cannot yield: the projectile must bounce back
    scene = preset("tiny", nose="hemispherical", impact_velocity=5.0,
                   material={"yield_stretch": 0.3, "ultimate_stretch": 0.6},
                   numerics={"end_time": 400e-6})
    return simulate(scene)


def test_slow_elastic_bounce_closes_the_energy_ledger(elastic_bounce):
    r = elastic_bounce
    assert r.outcome == "rebounded"
    assert r.history["broken"][-1] == 0.0 and r.history["plastic"][-1] == 0.0 and r.max_damage == 0.0
    # ledger with the contact term, at every output step (well under 1 %: docs/accuracy.md, energy section)
    assert np.max(r.history["balance_error"]) < 0.01
    # and the purely mechanical balance too: slow contact dissipates almost nothing
    assert r.mechanical_balance_error < 0.01


def test_perforation_ledger_closes(tiny_hemi_150):
    h = tiny_hemi_150.history
    assert h["plastic"][-1] > 0 and h["broken"][-1] > 0
    assert np.max(h["balance_error"]) < 0.02  # 2 %: bond breaking at O(dt) resolution
