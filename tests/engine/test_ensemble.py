"""Ensembles of lattice registrations on a tiny plate: members, statistics, the folded uncertainty."""
import math

import numpy as np
import pytest

from engine import preset, simulate_ensemble
from engine.ensemble import aggregate, member_offsets, member_scenes


@pytest.fixture(scope="module")
def four(tiny_hemi_150):
    return simulate_ensemble(tiny_hemi_150.scene, 4)


def test_offsets_cover_distinct_registrations_within_a_quarter_cell():
    dx = 0.5e-3
    offs = np.array(member_offsets(8, dx))
    assert offs.shape == (8, 2)
    assert np.all((offs >= 0) & (offs < dx / 2))
    # distinct points, none at the lattice-symmetric centre
    assert len({tuple(o) for o in offs.round(12)}) == 8 and np.all(np.hypot(*offs.T) > 0)


def test_members_run_on_the_full_plate_with_their_own_impact_point(four, tiny_hemi_150):
    summary, results = four
    assert len(results) == 4
    for r, (ox, oy) in zip(results, member_offsets(4, tiny_hemi_150.scene.effective_dx)):
        assert r.symmetry == "full" and r.n_points == 4 * tiny_hemi_150.n_points
        # the impact point stays where it was; the lattice moves under it
        assert (r.scene.projectile.axis_x, r.scene.projectile.axis_y) == (0.0, 0.0)
        assert r.scene.model_axis == pytest.approx((ox, oy), rel=1e-15)
        assert r.decided and r.outcome == "perforated"


def test_ensemble_statistics_and_uncertainty(four):
    summary, results = four
    e = summary["ensemble"]
    v = [r.residual_velocity for r in results]
    assert e["members"] == 4 and e["residual_velocity"] == v
    assert e["mean"] == pytest.approx(np.mean(v), rel=1e-14) == summary["residual_velocity"]
    assert e["std"] == pytest.approx(np.std(v, ddof=1), rel=1e-12)
    assert (e["min"], e["max"]) == (min(v), max(v))
    assert summary["velocity_drop"] == pytest.approx(150.0 - e["mean"])
    # the registration really moves the answer (the lattice symmetry is broken), by little
    assert 0.0 < e["std"] < 0.05 * summary["velocity_drop"] + 0.5
    # tiny's lattice is coarse's: its calibration (registration-free), extrapolated to the smaller
    # plate; coarse's registration-mean bias was not measured, so the single-run u stands for it
    from engine.uncertainty import calibration

    cal = calibration(results[0].scene)
    assert cal is not None and cal.bias is None
    assert summary["residual_velocity_uncertainty"] == pytest.approx(math.sqrt(cal.u_abs**2 + e["std"] ** 2 / 4))
    assert "ensemble of 4 perforated members" in summary["uncertainty_method"]
    assert "single-run u as the bias" in summary["uncertainty_method"]
    assert summary["decided"] and summary["outcome"] == "perforated"
    assert e["perforation_probability"] == 1.0 and e["perforated_members"] == 4
    assert e["std_of_mean"] == pytest.approx(e["std"] / 2)


def test_an_uncalibrated_discretisation_states_no_number(monkeypatch, four):
    from engine import uncertainty as U

    summary, results = four
    scene = results[0].scene
    monkeypatch.delitem(U.CALIBRATIONS, U.calibration_key(scene), raising=False)
    s = aggregate(scene, [r.summary() for r in results])
    # the members' spread leaves the lattice's own error out: no number, the spread stated beside
    assert s["residual_velocity_uncertainty"] is None
    assert "not calibrated" in s["uncertainty_method"] and "leaves that error out" in s["uncertainty_method"]
    assert s["ensemble"]["std_of_mean"] == pytest.approx(s["ensemble"]["std"] / 2)


def test_a_calibrated_discretisation_folds_its_bias_with_the_spread_of_the_mean(monkeypatch, four):
    from engine import uncertainty as U

    summary, results = four
    scene = results[0].scene
    key = U.calibration_key(scene)
    monkeypatch.setitem(U.CALIBRATIONS, key, U.Calibration(0.3, 0.0, "test", bias=0.2))
    s = aggregate(scene, [r.summary() for r in results])
    e = s["ensemble"]
    # the registration mean's bias, not the single-run u (which holds the registration spread already)
    assert s["residual_velocity_uncertainty"] == pytest.approx(math.sqrt(0.2**2 + e["std"] ** 2 / 4))
    monkeypatch.setitem(U.CALIBRATIONS, key, U.Calibration(0.3, 0.0, "test"))
    s = aggregate(scene, [r.summary() for r in results])
    assert s["residual_velocity_uncertainty"] == pytest.approx(math.sqrt(0.3**2 + e["std"] ** 2 / 4))


def test_ensemble_size_is_bounded():
    scene = preset("tiny")
    for n in (1, 65):
        with pytest.raises(ValueError, match="ensemble"):
            member_scenes(scene, n)


def test_a_registered_lattice_runs_the_full_model_and_refuses_the_quarter():
    from engine.model import build_model

    scene = preset("tiny", nose="hemispherical", impact_velocity=150.0, numerics={"registration": [0.3, 0.1]})
    assert not scene.centred and scene.model_axis == pytest.approx((0.15e-3, 0.05e-3))
    assert build_model(scene).symmetry == "full"
    with pytest.raises(ValueError, match="numerics.symmetry"):
        preset("tiny", numerics={"registration": [0.3, 0.1], "symmetry": "quarter"})
    with pytest.raises(ValueError, match="numerics.registration"):
        preset("tiny", numerics={"registration": [0.6, 0.0]})


def test_members_side_by_side_are_the_serial_members(four, tiny_hemi_150):
    from engine.ensemble_pool import simulate_ensemble_parallel

    summary, results = four
    par_summary, par = simulate_ensemble_parallel(tiny_hemi_150.scene, 4, workers=2)
    assert [r.residual_velocity for r in par] == [r.residual_velocity for r in results]
    for a, b in zip(par, results):
        assert a.n_steps == b.n_steps and a.decided_time == b.decided_time and a.scene == b.scene
        for k in a.history.columns:
            assert np.array_equal(a.history[k], b.history[k]), k
    drop = ("wall_time_s", "bond_updates_per_s")
    assert {k: v for k, v in par_summary.items() if k not in drop} == {k: v for k, v in summary.items() if k not in drop}


@pytest.fixture(scope="module")
def at_cap():
    # a 60 us cap stops both members mid-contact (conical 60 m/s on tiny perforates after ~200 us)
    return simulate_ensemble(preset("tiny", nose="conical", impact_velocity=60.0,
                                    numerics={"max_time": 60e-6, "threads": 1}), 2)


def test_undecided_members_are_no_shots_and_bound_the_residual_velocity_from_above(at_cap):
    summary, results = at_cap
    e = summary["ensemble"]
    assert not any(r.decided for r in results) and summary["outcome"] == "undecided" and not summary["decided"]
    # no decided member: no probability, the interval says nothing (it once said 0 of 2, 0.00-0.84)
    assert e["decided_members"] == 0 and e["perforation_probability"] is None and e["perforation_interval"] == [0.0, 1.0]
    # still moving at the cap: the residual velocity is at most the fastest member's speed there, not 0
    cap = max(abs(r.summary()["residual_velocity"]) for r in results)
    assert cap > 0.5 * 60.0 and summary["residual_velocity"] == cap
    assert summary["velocity_drop"] == pytest.approx(60.0 - cap)


def test_a_members_undecided_at_the_cap_leave_the_decided_ones_as_the_shots(at_cap, tiny_hemi_150):
    # real summaries of two scenes: the decided perforations of hemispherical 150 m/s and two runs
    # undecided at a 60 us cap, aggregated as one ensemble of 4 (only the counting is under test)
    scene = tiny_hemi_150.scene
    decided = [tiny_hemi_150.summary()] * 2
    undecided = [r.summary() for r in at_cap[1]]
    s = aggregate(scene, decided + undecided)
    e = s["ensemble"]
    assert e["members"] == 4 and e["decided_members"] == 2 and e["perforated_members"] == 2
    assert e["perforation_probability"] == 1.0
    # Clopper-Pearson for 2 of 2: lower bound 0.025^(1/2); over 4 members it would be 2 of 4
    assert e["perforation_interval"][0] == pytest.approx(0.025 ** 0.5) and e["perforation_interval"][1] == 1.0
    # the decided members agree; the undecided ones have no outcome to disagree with: open, not mixed
    assert s["outcome"] == "undecided" and not s["decided"] and s["outcome_confidence"] == "none"
    assert not any(w.startswith("members disagree") for w in s["warnings"]), s["warnings"]
    warning = next(w for w in s["warnings"] if w.startswith("2 of 4 members reached the cap undecided"))
    assert "the 2 decided members perforated" in warning and "upper bound" in warning
    assert s["residual_velocity"] == max(tiny_hemi_150.residual_velocity,
                                         *(abs(u["residual_velocity"]) for u in undecided))


def test_with_members_undecided_the_ensemble_mean_stays_the_perforated_members(at_cap):
    # two slow perforations (hemispherical 50 m/s, two registrations) slower than the undecided
    # members' speeds at the 60 us cap: the top-level figure is that upper bound, the mean is the
    # perforated members' (it once was the upper bound, with std and std_of_mean of the others)
    from engine import simulate

    slow = [simulate(sc).summary() for sc in member_scenes(preset("tiny", nose="hemispherical", impact_velocity=50.0,
                                                                  numerics={"threads": 1}), 2)]
    undecided = [r.summary() for r in at_cap[1]]
    perf = [x["residual_velocity"] for x in slow]
    top = max(abs(u["residual_velocity"]) for u in undecided)
    assert all(x["perforated"] and x["decided"] for x in slow) and top > max(perf)  # the case under test
    s = aggregate(preset("tiny", nose="hemispherical", impact_velocity=50.0), slow + undecided)
    e = s["ensemble"]
    assert s["residual_velocity"] == top and not s["decided"]
    assert e["mean"] == pytest.approx(sum(perf) / 2, rel=1e-12) and e["max"] == max(perf) and e["min"] == min(perf)


def test_member_warnings_that_differ_only_in_figures_are_stated_once_with_their_range():
    from engine.ensemble import merge_member_warnings
    from engine.uncertainty import RUN_ONE

    close = RUN_ONE + "Near the ballistic limit (the sheet took {}% of the impact speed) the residual velocity"
    domain = "a drop of {}% of the impact speed, outside the calibration runs' 4.8%-14.5% {{sic}}"
    members = [[close.format(44), domain.format(43.6)], [close.format(53), domain.format(52.7), domain.format(52.7)],
               [domain.format(-1.5)], []]
    out = merge_member_warnings(members, 4)
    assert out == sorted([
        "2 of 4 members' outcomes are uncertain: "
        + "Near the ballistic limit (the sheet took 44 to 53% of the impact speed) the residual velocity",
        # the range keeps the calibration's own "4.8%-14.5%" and a literal brace; a member's repeat counts once
        "a drop of -1.5 to 52.7% of the impact speed, outside the calibration runs' 4.8%-14.5% {sic} (3 of 4 members)",
    ]), out
    # a came-close text of one member says "a member's"; a hyphenated range or a thousands separator is text,
    # never merged into a range of its own
    assert merge_member_warnings([["range 30-40, 1,234 left"], ["range 35-50, 2,001 left"]], 2) == [
        "range 30-40, 1,234 left (1 of 2 members)", "range 35-50, 2,001 left (1 of 2 members)"]
    assert merge_member_warnings([[close.format(44)], []], 2) == [
        "a member's outcome is uncertain: Near the ballistic limit (the sheet took 44% of the impact speed) the "
        "residual velocity"]


def test_an_ensembles_warnings_hold_no_two_texts_that_differ_only_in_figures(four):
    import re

    from engine.ensemble import _NUMBER

    summary, results = four
    assert any(w for r in results for w in r.summary()["warnings"])  # the members do warn
    templates = [_NUMBER.sub("#", w) for w in summary["warnings"]]
    assert len(templates) == len(set(templates)), summary["warnings"]
    assert not any(re.match(r"outcome uncertain: run an ensemble", w) for w in summary["warnings"])
