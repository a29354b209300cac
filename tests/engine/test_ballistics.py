"""engine/ballistics.py against closed forms: V50 from seeded synthetic shots of a known probit or
logistic law (interval coverage over many seeds, against a binomial bound on the nominal 95 %), the
separated and one-sided cases, the Lambert-Jonas / Recht-Ipson fit on exact and noisy curves, the
absorbed energy."""
import math

import numpy as np
import pytest
from scipy import stats

from engine.ballistics import (
    CHI2_1,
    U_FLOOR,
    absorbed_energy,
    bracket,
    lambert_jonas,
    limit_agreement,
    recht_ipson_fit,
    shots_of,
    v50_fit,
)

MU, SIGMA = 100.0, 8.0  # m/s: the synthetic law's V50 and spread
SPEEDS = np.repeat(np.arange(85.0, 116.0, 5.0), 4)  # 7 speeds x 4 shots: a small gas-gun series


def binomial_band(n: int, p: float, k: float = 3.0) -> tuple[float, float]:
    """Counts of n seeds within k standard deviations of the binomial mean n p (k = 3: a correct
    interval falls outside with probability ~0.3 %)."""
    sd = math.sqrt(n * p * (1 - p))
    return n * p - k * sd, n * p + k * sd


def coverage(link: str, seeds: int) -> tuple[int, list]:
    z = (SPEEDS - MU) / SIGMA
    p = stats.norm.cdf(z) if link == "probit" else 1.0 / (1.0 + np.exp(-z))
    hits, widths = 0, []
    for seed in range(seeds):
        y = np.random.default_rng(seed).random(len(SPEEDS)) < p
        f = v50_fit(SPEEDS, y, link)
        lo, hi = f["interval"]
        hits += (lo is None or lo <= MU) and (hi is None or MU <= hi)
        widths.append(math.inf if lo is None or hi is None else hi - lo)
    return hits, widths


def test_chi2_threshold_is_the_95_percent_quantile_of_one_degree_of_freedom():
    # chi2(1) quantile = z^2 of the two-sided 95 % normal quantile: 1.959964^2
    assert CHI2_1 == pytest.approx(stats.norm.ppf(0.975) ** 2, rel=1e-12)


def test_probit_v50_interval_covers_the_true_v50_at_the_nominal_rate():
    n = 200
    hits, widths = coverage("probit", n)
    lo, hi = binomial_band(n, 0.95)
    assert lo <= hits <= min(hi, n - 1), hits  # (measured: 184 of 200)
    # the interval is as wide as the information in the shots says: 2 x 1.96 x the asymptotic standard
    # error of V50 from the probit's Fisher information (Finney 1971), within 25 % (the profile interval of
    # 28 shots departs from the asymptotic one by the sampling of the spread; measured 6 %)
    z = (SPEEDS - MU) / SIGMA
    P, phi = stats.norm.cdf(z), stats.norm.pdf(z)
    wgt = phi**2 / (P * (1 - P))
    info = np.array([[wgt.sum(), (wgt * z).sum()], [(wgt * z).sum(), (wgt * z * z).sum()]]) / SIGMA**2
    asymptotic = 2 * 1.959964 * math.sqrt(np.linalg.inv(info)[0, 0])
    assert np.median(widths) == pytest.approx(asymptotic, rel=0.25)


def test_logistic_v50_interval_covers_the_true_v50_at_the_nominal_rate():
    n = 100
    hits, _ = coverage("logistic", n)
    lo, hi = binomial_band(n, 0.95)
    assert lo <= hits <= min(hi, n - 1), hits


def test_exact_probit_data_give_its_v50_and_spread():
    # shots whose perforated share at each speed is the law's probability (to 1/1000): the maximum
    # likelihood sits at the law's parameters up to that rounding (0.5 m/s on V50 is ~20x its effect)
    speeds, perf = [], []
    for v in (90.0, 95.0, 100.0, 105.0, 110.0):
        k = int(round(1000 * stats.norm.cdf((v - MU) / SIGMA)))
        speeds += [v] * 1000
        perf += [True] * k + [False] * (1000 - k)
    f = v50_fit(speeds, perf)
    assert f["v50"] == pytest.approx(MU, abs=0.5) and f["spread"] == pytest.approx(SIGMA, rel=0.05)
    lo, hi = f["interval"]
    assert lo < f["v50"] < hi and hi - lo < 2.0  # 5000 shots pin it to about a metre per second
    assert f["method"].startswith("probit maximum likelihood")


def test_separated_shots_give_the_bracket_only_where_the_shots_bound_it():
    # separated shots: no spread estimable (s -> 0), V50 the bracket's midpoint, the interval the
    # profile one with s free. Just outside the bracket n stops at its low end each have P(perforate)
    # >= 1/2, so the statistic is >= 2 n log 2: with n = 3 that passes 3.841 and the interval is the
    # bracket; with n = 2 (2.77) it is not, and the interval reaches beyond it
    three = v50_fit([38.0] * 3 + [40.0] * 3, [False] * 3 + [True] * 3)
    assert three["method"].startswith("bracket (separated)") and three["spread"] is None
    assert three["v50"] == 39.0 and three["interval"] == pytest.approx([38.0, 40.0], abs=1e-6)
    two = v50_fit([38.0] * 2 + [40.0] * 2, [False] * 2 + [True] * 2)
    lo, hi = two["interval"]
    assert lo is not None and hi is not None and lo < 38.0 - 0.1 and hi > 40.0 + 0.1
    # one shot each side: the profile only flattens to 4 log 2 = 2.77 < 3.841, nothing bounds V50
    one = v50_fit([38.0, 40.0], [False, True])
    assert one["v50"] == 39.0 and one["interval"] == [None, None] and "open" in one["method"]
    b = bracket([30, 40, 50, 50, 60], [False, False, False, True, True])
    assert b["highest_without_perforation"] == 40.0 and b["lowest_all_perforated"] == 60.0 and b["ordered"]


def test_both_outcomes_at_one_speed_never_give_a_zero_width_interval():
    # 3 of 4 through at 40 m/s and nothing else: any spread fits, V50 is bounded on neither side
    # (before: "40 to 40", which a refinement took as met)
    only = v50_fit([40.0] * 4, [True, True, True, False])
    assert only["v50"] == 40.0 and only["interval"] == [None, None]
    # with 4 of 4 through at 42 too: V50 is most likely below 40 (3 of 4 went through there), so the
    # interval may not start at 40 (before: the bracket 40-42)
    edge = v50_fit([40.0] * 4 + [42.0] * 4, [True, True, True, False] + [True] * 4)
    lo, hi = edge["interval"]
    assert edge["method"].startswith("bracket (separated at 40 m/s)") and (lo is None or lo < 39.0)
    assert hi is not None and 40.0 < hi < 42.0
    # and with 0 of 4 at 38: bounded on both sides, around the shared speed
    mid = v50_fit([38.0] * 4 + [40.0] * 4 + [42.0] * 4, [False] * 4 + [True, True, True, False] + [True] * 4)
    lo, hi = mid["interval"]
    assert mid["v50"] == 40.0 and 38.0 <= lo < 40.0 < hi <= 42.0


def test_separated_single_shots_are_covered_near_the_nominal_rate():
    # one shot per speed on a 2 m/s grid about a probit of V50 40.3 m/s, s 1.5 m/s (about the
    # registration scatter of the tiny lattice): mostly separated. The bracket alone covered V50 in
    # about half of the seeds; the profile interval with s free, measured: 179 of 200 (89.5 %).
    # Below 95 % as small sensitivity tests are; the bound asks for 85 %, far above the bracket's.
    speeds = np.arange(30.0, 51.0, 2.0)
    p = stats.norm.cdf((speeds - 40.3) / 1.5)
    hits = separated = 0
    for seed in range(200):
        f = v50_fit(speeds, np.random.default_rng(seed).random(len(speeds)) < p)
        lo, hi = f["interval"]
        hits += (lo is None or lo <= 40.3) and (hi is None or 40.3 <= hi)
        separated += f["method"].startswith("bracket")
    assert separated > 150 and hits >= 170, (hits, separated)


def test_one_sided_shots_bound_v50_only_where_enough_shots_do():
    # every shot one outcome: no estimate, a bound where the profile (s free) falls by 3.841. Just
    # past the edge its n shots each get P <= 1/2 of their outcome: 2 n log 2, which 3 shots pass at
    # once (the bound is the edge) and 2 never do (before: 'V50 below 30 m/s at 95 %' from 2 runs)
    three = v50_fit([30.0] * 3, [True] * 3)
    assert three["v50"] is None and three["interval"] == [None, pytest.approx(30.0, abs=1e-6)]
    assert three["method"].startswith("bound")
    stops = v50_fit([40.0] * 3, [False] * 3)
    assert stops["interval"] == [pytest.approx(40.0, abs=1e-6), None]
    two = v50_fit([30, 40], [True, True])
    assert two["v50"] is None and two["interval"] == [None, None] and two["method"].startswith("no bound")
    # spread shots: the bound lies past the edge, where the profile crosses the threshold
    spread = v50_fit([150.0, 160.0, 170.0], [True] * 3)
    assert 150.0 < spread["interval"][1] < 160.0
    assert bracket([30, 40], [False, False]) == {"highest_without_perforation": 40.0, "lowest_all_perforated": None,
                                                 "ordered": True, "unit": "m/s"}


def test_overlapping_shots_give_an_interval_around_the_estimate():
    # stopped shots above perforating ones: the estimate exists, and at each bound of its interval the
    # likelihood-ratio statistic is the chi2 threshold (profile recomputed here by brute force over s)
    v = [30, 35, 40, 45, 50, 55, 60, 65, 70, 75]
    y = [False, False, False, True, False, True, False, True, True, True]
    f = v50_fit(v, y)
    lo, hi = f["interval"]
    assert f["method"].startswith("probit maximum likelihood") and lo < f["v50"] < hi

    def profile(mu: float) -> float:
        s = np.exp(np.linspace(np.log(0.01), np.log(1e4), 20001))[:, None]
        z = (np.asarray(v, float)[None, :] - mu) / s
        return float(np.max(np.sum(np.where(y, stats.norm.logcdf(z), stats.norm.logcdf(-z)), axis=1)))
    top = profile(f["v50"])
    for edge in (lo, hi):
        assert 2 * (top - profile(edge)) == pytest.approx(CHI2_1, abs=0.01)  # the grid's resolution
    b = bracket(v, y)
    assert b["highest_without_perforation"] == 60.0 and b["lowest_all_perforated"] == 45.0 and not b["ordered"]
    # six alternating shots: even s -> infinity (every P = 1/2) costs less than the threshold, so the
    # profile only flattens and the interval is open (before: +-23,000 m/s, the cap of s as a bound)
    six = v50_fit([40, 45, 50, 55, 60, 65], [False, True, False, True, False, True])
    assert six["interval"] == [None, None]
    assert not bracket([40, 45, 50, 55, 60, 65], [False, True, False, True, False, True])["ordered"]


def test_shots_of_points_count_every_member():
    v, y = shots_of([{"impact_velocity": 40.0, "members": 4, "perforated_members": 3},
                     {"impact_velocity": 30.0, "members": 1, "perforated_members": 0}])
    assert v == [40.0] * 4 + [30.0] and y == [True, True, True, False, False]


A, P, V_BL = 0.85, 2.6, 61.0  # a synthetic Lambert-Jonas curve (m/s)
V_I = np.arange(70.0, 201.0, 10.0)


def test_lambert_jonas_fit_recovers_an_exact_curve():
    f = recht_ipson_fit(V_I, lambert_jonas(V_I, A, P, V_BL), [0.5] * len(V_I))
    assert f["fitted"] and f["method"].startswith("a, p, v_bl free")
    # exact data: the least squares reach the parameters to the solver's tolerance (1e-6 relative asked)
    assert f["a"] == pytest.approx(A, rel=1e-6) and f["p"] == pytest.approx(P, rel=1e-6)
    assert f["v_bl"] == pytest.approx(V_BL, rel=1e-6)
    assert max(abs(r) for r in f["residuals"]) < 1e-6 and f["dof"] == len(V_I) - 3


def test_recht_ipson_with_few_points_fixes_p_at_2():
    x = np.array([70.0, 100.0, 150.0])
    f = recht_ipson_fit(x, lambert_jonas(x, A, 2.0, V_BL), [None, 0.5, 0.5])
    assert f["fitted"] and f["p"] == 2.0 and f["p_u"] is None and "p = 2 fixed" in f["method"]
    assert f["a"] == pytest.approx(A, rel=1e-6) and f["v_bl"] == pytest.approx(V_BL, rel=1e-6)
    assert f["points_at_u_floor"] == 1 and f["u_floor"] == U_FLOOR
    assert not recht_ipson_fit([100.0], [50.0], [1.0])["fitted"]


def test_lambert_jonas_uncertainties_cover_the_truth_under_noise():
    # Gaussian noise of the stated u: each parameter within 2 of its standard errors in ~95.4 % of the seeds
    n, u = 100, 0.5
    y = lambert_jonas(V_I, A, P, V_BL)
    hits = np.zeros(3)
    for seed in range(n):
        noisy = y + np.random.default_rng(seed).normal(0.0, u, len(V_I))
        f = recht_ipson_fit(V_I, noisy, [u] * len(V_I))
        hits += [abs(f["a"] - A) < 2 * f["a_u"], abs(f["p"] - P) < 2 * f["p_u"], abs(f["v_bl"] - V_BL) < 2 * f["v_bl_u"]]
    lo, _ = binomial_band(n, 0.9545)
    assert np.all(hits >= lo), hits  # (measured: 96, 95, 97 of 100)


def test_limit_agreement_compares_the_intervals():
    ri = {"fitted": True, "v_bl": 50.0, "v_bl_u": 1.0, "v_bl_interval": [48.04, 51.96]}
    assert limit_agreement({"v50": 51.0, "interval": [49.0, 53.0]}, ri)["agree"] is True
    far = limit_agreement({"v50": 60.0, "interval": [57.0, 63.0]}, ri)
    assert far["agree"] is False and "disagree" in far["note"]
    assert limit_agreement({"v50": None, "interval": [None, 30.0]}, ri)["compared"] is False


def test_absorbed_energy_and_its_uncertainty():
    e, u = absorbed_energy(0.03, 100.0, 60.0, 2.0)
    assert e == pytest.approx(0.5 * 0.03 * (100.0**2 - 60.0**2), rel=1e-15) == pytest.approx(96.0)
    # first order: |dE/dv_r| u = M v_r u, checked by a central difference of E
    h = 1e-4
    slope = (absorbed_energy(0.03, 100.0, 60.0 + h, None)[0] - absorbed_energy(0.03, 100.0, 60.0 - h, None)[0]) / (2 * h)
    assert u == pytest.approx(abs(slope) * 2.0, rel=1e-8)
    assert absorbed_energy(0.03, 100.0, 0.0, None) == (150.0, None)


def test_an_unphysical_curve_fit_says_so():
    # a = m_p / (m_p + m_plug) <= 1 (Recht & Ipson 1963): an exact curve with a = 1.2 is fitted as such
    # and flagged; the test's own curve (a = 0.85, u stated) has nothing to flag
    over = recht_ipson_fit(V_I, lambert_jonas(V_I, 1.2, P, V_BL), [0.5] * len(V_I))
    assert over["a"] == pytest.approx(1.2, rel=1e-6) and any(c.startswith("a = 1.2") for c in over["cautions"])
    assert recht_ipson_fit(V_I, lambert_jonas(V_I, A, P, V_BL), [0.5] * len(V_I))["cautions"] == []
    # no u stated on any point: the interval of v_bl rests on the assumed floor, and says so
    bare = recht_ipson_fit(V_I, lambert_jonas(V_I, A, P, V_BL), [None] * len(V_I))
    assert bare["points_at_u_floor"] == len(V_I) and any("no stated u" in c for c in bare["cautions"])
    # three noisy points: v_bl 15.6 +- 11.2 m/s, whose 1.96 sigma reach below 0: the interval stops at 0
    noisy = recht_ipson_fit([20.0, 30.0, 40.0], [10.0, 25.0, 30.0], [10.0] * 3)
    assert noisy["v_bl"] - 1.96 * noisy["v_bl_u"] < 0.0 and noisy["v_bl_interval"][0] == 0.0


def test_outcomes_that_fall_with_speed_give_no_v50_and_bad_speeds_are_refused():
    # a perforation at 40 and a stop at 60 m/s: the best probit is the flat one (s at the search's
    # cap), not an estimate (before: 'maximum likelihood', V50 49.97 m/s, spread 2e7 m/s)
    f = v50_fit([40.0] * 10 + [60.0] * 10, [True] * 10 + [False] * 10)
    assert f["v50"] is None and f["spread"] is None and f["interval"] == [None, None]
    assert f["method"].startswith("no increasing law fits")
    for bad in ([30.0, math.nan, 50.0], [0.0] * 3, [30.0, math.inf]):
        with pytest.raises(ValueError, match="finite number > 0"):
            v50_fit(bad, [False] + [True] * (len(bad) - 1))
