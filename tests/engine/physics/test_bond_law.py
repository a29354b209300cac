"""Bond laws: load, yield, unload, reload and break sequences (closed-form expectations)."""
import math

import pytest

from engine.physics.bond_law import NEVER_YIELDS, ductile
from engine.physics.constants import brittle_critical_stretch, bulk_modulus, ductile_fracture_energy, micromodulus
from engine.scene import Material

SY, SU = 0.006, 0.03


def drive(path):
    """Apply a sequence of total stretches to one ductile bond; return (s_e, sp, broken) per step."""
    sp, out, broken = 0.0, [], False
    for s in path:
        se, d_sp, broken = ductile(s, sp, SY, SU)
        sp = s - se if d_sp != 0.0 else sp
        out.append((se, sp, broken))
        if broken:
            break
    return out


def test_elastic_below_yield_is_linear_and_reversible():
    for _se, sp, br in drive([0.001, 0.004, 0.0059, 0.002, 0.0, -0.003]):
        assert sp == 0.0 and not br
    assert drive([0.004])[0][0] == 0.004


def test_yield_holds_force_and_tracks_plastic_stretch():
    out = drive([0.004, 0.008, 0.012])
    assert out[1] == pytest.approx((SY, 0.008 - SY, False))
    assert out[2] == pytest.approx((SY, 0.012 - SY, False))


def test_unload_is_elastic_from_the_permanent_set():
    out = drive([0.012, 0.010, 0.006, 0.012])
    sp = 0.012 - SY
    assert out[1] == pytest.approx((0.010 - sp, sp, False))  # elastic unloading, sp unchanged
    assert out[2] == pytest.approx((0.0, sp, False))         # zero force at the permanent set
    assert out[3] == pytest.approx((SY, sp, False))          # reload reaches yield exactly where it left


def test_unloading_into_compression_yields_in_compression():
    out = drive([0.012, -0.002])
    sp = 0.012 - SY
    # elastic range is sp +- s_y: -0.002 - sp = -0.008 < -s_y, so the bond yields back
    assert out[1] == pytest.approx((-SY, -0.002 + SY, False))
    assert out[1][1] < sp


def test_breaks_at_ultimate_total_stretch_and_reports_stored_stretch():
    out = drive([0.01, 0.02, 0.0299, 0.03])
    assert not out[2][2]
    se, sp, br = out[3]
    assert br and se == pytest.approx(SY)


def test_brittle_pmb_breaks_at_s0_without_plasticity():
    def brittle(s):  # how the model runs a brittle bond: a ductile one that never yields
        return ductile(s, 0.0, NEVER_YIELDS, 0.002)

    assert brittle(0.0019) == (0.0019, 0.0, False)
    assert brittle(0.002)[2]
    assert brittle(0.5)[1] == 0.0  # no plastic stretch however far it is pulled
    assert brittle(-0.5) == (-0.5, 0.0, False)  # no failure in compression


def test_constants_closed_forms():
    m = Material()
    delta = 3.015 * 0.25e-3
    K = m.youngs_modulus / 1.5  # nu = 1/4
    assert bulk_modulus(m.youngs_modulus, m.poisson_ratio) == pytest.approx(K, rel=1e-15)
    assert micromodulus(K, delta) == pytest.approx(18 * K / (math.pi * delta**4), rel=1e-15)
    s0 = brittle_critical_stretch(m.youngs_modulus, m.fracture_toughness, K, delta)
    # inverse of s0: G0 = 9 K delta s0^2 / 5 must give back K_Ic^2/E
    assert 9 * K * delta * s0**2 / 5 == pytest.approx(m.fracture_toughness**2 / m.youngs_modulus, rel=1e-12)
    # G of an elastic-perfectly-plastic bond grows with delta at fixed s_y, s_u
    assert ductile_fracture_energy(K, 2 * delta, m.yield_stretch, m.ultimate_stretch) == pytest.approx(
        2 * ductile_fracture_energy(K, delta, m.yield_stretch, m.ultimate_stretch))


@pytest.mark.parametrize("delta", [0.5e-3, 0.75375e-3, 1.5e-3])
def test_ultimate_stretch_horizon_holds_the_fracture_energy(delta):
    from engine.presets import preset

    ref = 0.75375e-3
    scene = preset("standard", material={"ultimate_stretch_horizon": ref}, numerics={"horizon": delta})
    m = scene.material
    # the scaled s_u gives the fracture energy of the given s_u at the reference horizon
    K = bulk_modulus(m.youngs_modulus, m.poisson_ratio)
    assert ductile_fracture_energy(K, delta, m.yield_stretch, scene.ultimate_stretch) == pytest.approx(
        ductile_fracture_energy(K, ref, m.yield_stretch, m.ultimate_stretch), rel=1e-12)
    assert (scene.ultimate_stretch > m.ultimate_stretch) == (delta < ref)
    unscaled = preset("standard", numerics={"horizon": delta}, material={"ultimate_stretch_horizon": None})
    assert unscaled.ultimate_stretch == m.ultimate_stretch
