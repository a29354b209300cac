"""Richardson extrapolation used by `pdimpact bench --accuracy` (closed forms)."""
import numpy as np
import pytest

from pdimpact.bench import LADDER, richardson


@pytest.mark.parametrize("p", [1.0, 1.7, 2.0])
def test_recovers_order_and_limit_on_unequal_ratios(p):
    h = np.array(LADDER)
    v = 80.0 + 35.0 * h**p / h[0] ** p
    ext = richardson(h, v)
    assert ext["ok"]
    assert ext["order"] == pytest.approx(p, rel=1e-6)
    assert ext["v_star"] == pytest.approx(80.0, rel=1e-9)


def test_refuses_a_non_monotone_sequence():
    h = np.array(LADDER)
    ext = richardson(h, np.array([90.0, 88.0, 89.0, 88.5, 88.9]))
    assert not ext["ok"] and "not monotone" in ext["reason"]
