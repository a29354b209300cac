"""Near the ballistic limit, where one run's outcome flips with the lattice's registration: a stopped
run that came close says so, a rebound keeps its signed speed, an ensemble counts perforations as
shots and never averages a stopped member's 0 into the residual velocity."""
import math

import numpy as np
import pytest

from engine import preset, simulate
from engine.ensemble import aggregate, binomial_interval
from engine.result import CLOSE_FOOTPRINT_DAMAGE
from engine.solver.stop_rule import QUIET_WINDOW, REBOUND_FRACTION

SHIFTED = (0.3535533905932738, 0.1464466094067262)  # the reference registration (presets.REGISTRATION)


@pytest.fixture(scope="module")
def at_40():
    """tiny, hemispherical, 40 m/s: the symmetric lattice rebounds, the shifted one perforates."""
    base = preset("tiny", nose="hemispherical", impact_velocity=40.0, numerics={"threads": 1})
    shifted = preset("tiny", nose="hemispherical", impact_velocity=40.0,
                     numerics={"threads": 1, "registration": SHIFTED})
    return base, simulate(base), simulate(shifted)


def test_a_rebound_at_the_limit_is_loud_and_keeps_its_signed_speed(at_40):
    _, stopped, _ = at_40
    s = stopped.summary()
    assert s["outcome"] == "rebounded" and not s["perforated"] and s["residual_velocity"] == 0.0
    # the signed speed it flies off with: moving back, as the history ends
    assert s["rebound_velocity"] == stopped.history["velocity"][-1] < -REBOUND_FRACTION * 40.0
    # decided once the sheet let go, or 50 us after the stop with the sheet still pushing: then it says so
    if stopped.decided_time - stopped.last_contact_time < QUIET_WINDOW:
        assert stopped.decided_time - stopped.first_contact_time > 0
        assert any("still touched the projectile" in w for w in s["warnings"]), s["warnings"]
    # the sheet under the nose was nearly through: not a certain outcome
    assert s["footprint_damage"] >= CLOSE_FOOTPRINT_DAMAGE
    assert s["outcome_confidence"] == "low"
    assert any(w.startswith("outcome uncertain: run an ensemble") for w in s["warnings"]), s["warnings"]


def test_a_clear_rebound_is_confident():
    r = simulate(preset("tiny", nose="hemispherical", impact_velocity=15.0, numerics={"threads": 1}))
    s = r.summary()
    assert s["outcome"] in ("rebounded", "embedded") and s["rebound_velocity"] is not None
    assert s["footprint_damage"] < CLOSE_FOOTPRINT_DAMAGE and s["outcome_confidence"] == "high"
    assert not any("outcome uncertain" in w for w in s["warnings"])
    # a rebound's kinetic energy is what the projectile still has: 1/2 M v^2 of that signed speed
    ke = r.history["ke_projectile"][-1]
    assert ke == pytest.approx(0.5 * r.scene.projectile.mass * s["rebound_velocity"] ** 2, rel=1e-9)
    assert abs(s["rebound_velocity"]) < 15.0  # the sheet never gives more than it took
    if s["outcome"] == "rebounded":  # it flew off: decided a quiet window after the sheet let go
        assert r.decided_time - r.last_contact_time >= QUIET_WINDOW
        assert not any("still touched" in w for w in s["warnings"])


def test_the_registration_flips_the_outcome(at_40):
    _, stopped, through = at_40
    assert stopped.outcome == "rebounded" and through.outcome == "perforated"
    assert through.residual_velocity > 0.0 and through.summary()["rebound_velocity"] is None


def test_an_ensemble_counts_shots_and_averages_only_the_perforated(at_40):
    scene, stopped, through = at_40
    members = [through.summary(), stopped.summary(), through.summary(), through.summary()]
    s = aggregate(scene, members)
    e = s["ensemble"]
    assert s["outcome"] == "mixed" and not s["perforated"] and s["outcome_confidence"] == "low"
    assert e["perforated_members"] == 3 and e["perforation_probability"] == 0.75
    lo, hi = e["perforation_interval"]
    assert lo < 0.75 < hi and (lo, hi) == binomial_interval(3, 4)
    # the mean of the perforated members, the stopped member's 0 not averaged in
    assert s["residual_velocity"] == pytest.approx(through.residual_velocity)
    assert e["residual_velocity"] == [m["residual_velocity"] for m in members]
    assert any("members disagree" in w and "3 of 4" in w for w in s["warnings"])


def test_clopper_pearson_against_its_closed_forms():
    # k = 0: upper bound 1 - (alpha/2)^(1/n); k = n: lower bound (alpha/2)^(1/n)
    for n in (1, 4, 10):
        assert binomial_interval(0, n) == (0.0, pytest.approx(1.0 - 0.025 ** (1.0 / n), rel=1e-12))
        assert binomial_interval(n, n) == (pytest.approx(0.025 ** (1.0 / n), rel=1e-12), 1.0)
    # symmetric: the interval of k is the mirror of that of n - k
    lo, hi = binomial_interval(3, 10)
    lo2, hi2 = binomial_interval(7, 10)
    assert (lo, hi) == (pytest.approx(1.0 - hi2, abs=1e-12), pytest.approx(1.0 - lo2, abs=1e-12))
    # the beta-quantile form of the same interval (scipy), to bisection's last bits
    from scipy.stats import beta

    for k, n in ((1, 4), (3, 4), (5, 16), (30, 64)):
        lo, hi = binomial_interval(k, n)
        assert lo == pytest.approx(beta.ppf(0.025, k, n - k + 1), abs=1e-12)
        assert hi == pytest.approx(beta.ppf(0.975, k + 1, n - k), abs=1e-12)
    # and it covers: for p = 0.3, n = 10 the coverage is at least 95 % (exact binomial sum)
    p, n = 0.3, 10
    cover = sum(math.comb(n, k) * p**k * (1 - p) ** (n - k) for k in range(n + 1)
                if binomial_interval(k, n)[0] <= p <= binomial_interval(k, n)[1])
    assert cover >= 0.95


def test_an_ensemble_of_stopped_members_has_no_residual_velocity(at_40):
    scene, stopped, _ = at_40
    s = aggregate(scene, [stopped.summary(), stopped.summary()])
    assert s["outcome"] == "rebounded" and s["residual_velocity"] == 0.0
    assert s["residual_velocity_uncertainty"] == 0.0 and s["ensemble"]["perforation_probability"] == 0.0
    assert s["rebound_velocity"] == pytest.approx(stopped.summary()["rebound_velocity"])
    assert np.isclose(s["ensemble"]["perforation_interval"][1], 1.0 - 0.025 ** 0.5)


# -- where the closeness check was not measured (docs/results.md, "Near the ballistic limit") --------
def test_the_closeness_check_is_measured_on_the_tiny_and_coarse_lattice_only():
    from engine.uncertainty import closeness_unchecked

    assert closeness_unchecked(preset("tiny")) == [] and closeness_unchecked(preset("coarse")) == []
    assert any("4-layer lattice" in w for w in closeness_unchecked(preset("standard")))
    thin = preset("tiny", plate={"thickness": 0.5e-3})
    assert any("plate.thickness" in w for w in closeness_unchecked(thin))
    off = preset("coarse", numerics={"surface_correction": False})
    assert any("numerics.surface_correction" in w for w in closeness_unchecked(off))


def test_a_stopped_run_with_no_sign_where_the_check_was_not_measured_says_unchecked():
    # a 0.5 mm sheet (1 layer) at 5 m/s: far under its limit (~13 m/s), but nothing measured says so
    s = simulate(preset("tiny", nose="hemispherical", impact_velocity=5.0, plate={"thickness": 0.5e-3},
                        numerics={"threads": 1})).summary()
    assert s["outcome"] in ("rebounded", "embedded") and s["failure"]["hole_diameter"] == 0.0
    assert s["outcome_confidence"] == "unchecked"
    w = [x for x in s["warnings"] if x.startswith("outcome not checked against the ballistic limit")]
    assert len(w) == 1 and "1-layer lattice" in w[0] and "plate.thickness" in w[0], s["warnings"]
    assert not any("outcome uncertain" in x for x in s["warnings"])


def test_a_sheet_torn_into_petals_or_open_under_a_stopped_nose_came_close():
    """coarse on a 0.5 mm sheet (limit about 13 m/s): at 13 m/s on a shifted lattice the nose sticks in
    petals with a footprint damage under 0.2; at 12 m/s the symmetric lattice rebounds through an open
    sheet. Both are close (the symmetric lattice perforates at 13 m/s)."""
    torn = simulate(preset("coarse", nose="hemispherical", impact_velocity=13.0, plate={"thickness": 0.5e-3},
                           numerics={"threads": 1, "registration": (0.35, 0.15)}))
    s = torn.summary()
    assert s["outcome"] in ("rebounded", "embedded") and s["footprint_damage"] < CLOSE_FOOTPRINT_DAMAGE
    assert s["failure"]["mode"] == "petals" and s["outcome_confidence"] == "low"
    assert any(x.startswith("outcome uncertain: run an ensemble") and "tore into petals" in x for x in s["warnings"])
    opened = simulate(preset("coarse", nose="hemispherical", impact_velocity=12.0, plate={"thickness": 0.5e-3},
                             numerics={"threads": 1})).summary()
    assert opened["outcome"] in ("rebounded", "embedded") and opened["failure"]["mode"] == "none"
    assert opened["footprint_damage"] < CLOSE_FOOTPRINT_DAMAGE and opened["failure"]["hole_diameter"] > 0.0
    assert opened["outcome_confidence"] == "low"
    assert any("is open (a hole" in x for x in opened["warnings"]), opened["warnings"]


def test_switching_off_a_correction_leaves_the_calibrated_domain():
    s = simulate(preset("coarse", nose="hemispherical", impact_velocity=180.0,
                        numerics={"threads": 1, "surface_correction": False})).summary()
    assert s["perforated"] and "extrapolated" in s["uncertainty_method"]
    assert any(w.startswith("outside the calibration's domain") and "numerics.surface_correction" in w
               for w in s["warnings"]), s["warnings"]


def test_an_ensemble_states_no_spread_it_did_not_measure(at_40):
    scene, stopped, through = at_40
    one = aggregate(scene, [through.summary()] + [stopped.summary()] * 3)
    e = one["ensemble"]
    assert e["perforated_members"] == 1 and e["mean"] == e["min"] == e["max"] == through.residual_velocity
    assert e["std"] is None and e["std_of_mean"] is None  # one perforated member: no spread, not a spread of 0
    none = aggregate(scene, [stopped.summary()] * 4)
    e = none["ensemble"]
    assert none["residual_velocity"] == 0.0 and none["outcome"] == "rebounded"  # 0 by definition
    assert e["mean"] is None and e["min"] is None and e["max"] is None and e["std"] is None


def test_an_ensemble_is_the_check_its_members_could_not_make():
    # four agreeing stops where the closeness check was not measured: the ensemble's shots check it
    from engine.uncertainty import UNCHECKED

    scene = preset("tiny", nose="hemispherical", impact_velocity=5.0, plate={"thickness": 0.5e-3},
                   numerics={"threads": 1})
    member = simulate(scene).summary()
    assert member["outcome_confidence"] == "unchecked" and any(w.startswith(UNCHECKED) for w in member["warnings"])
    s = aggregate(scene, [member] * 4)
    assert s["outcome_confidence"] == "high" and s["ensemble"]["perforation_probability"] == 0.0
    assert not any(w.startswith(UNCHECKED) for w in s["warnings"])
    # two agreeing stops leave a perforation probability up to 0.84: not a check
    two = aggregate(scene, [member] * 2)
    assert two["outcome_confidence"] == "unchecked" and any(w.startswith(UNCHECKED) for w in two["warnings"])


def test_an_ensemble_of_close_stops_does_not_ask_for_an_ensemble(at_40):
    scene, stopped, _ = at_40
    s = aggregate(scene, [stopped.summary()] * 4)
    assert s["outcome"] == "rebounded" and s["outcome_confidence"] == "low"
    assert not any("run an ensemble" in w for w in s["warnings"]), s["warnings"]
    lo, hi = binomial_interval(0, 4)
    assert any(w.startswith("all 4 members rebounded but 4 came close") and f"{hi:.2f}" in w for w in s["warnings"])


def test_an_ensemble_of_near_limit_perforations_says_so_without_calling_them_close(at_40):
    # every member through but each lost over 25 % of its speed: certain perforation, sensitive v_r
    scene, _, through = at_40
    assert through.summary()["outcome_confidence"] == "low"
    s = aggregate(scene, [through.summary()] * 4)
    assert s["outcome"] == "perforated" and s["outcome_confidence"] == "low"
    assert s["ensemble"]["perforation_probability"] == 1.0
    assert not any("came close" in w or "outcome uncertain: run an ensemble" in w for w in s["warnings"]), s["warnings"]
    lo, _ = binomial_interval(4, 4)
    assert any(w.startswith("all 4 members perforated but 4 lost over 25%") and f"{lo:.2f}-1.00" in w
               for w in s["warnings"]), s["warnings"]
