"""The accuracy report's pooling of stored runs (pdimpact/accuracy_report.py), on the real store."""
import json
from pathlib import Path

from pdimpact.accuracy import PAPER_CASES
from pdimpact.accuracy_report import calibrate, registration, registration_spread

STORE = Path(__file__).resolve().parents[2] / "docs" / "accuracy" / "runs.jsonl"


def _records() -> list:
    return [json.loads(line) for line in STORE.read_text().splitlines() if line.strip()]


def _paper(r) -> bool:
    """Not a held-out case: the paper's projectile, or the registration study's sub-cell axis shifts
    (its registrations, given as projectile overrides)."""
    return r["study"] in ("registration", "registration-column") or not (r.get("overrides") or {}).get("projectile")


def test_the_store_holds_held_out_runs_at_a_paper_case_s_nose_and_speed():
    # what the next test guards against must be in the store, or that test cannot fail
    paper = {(n, float(v)) for n, v in PAPER_CASES}
    assert any(not _paper(r) and (r["nose"], float(r["impact_velocity"])) in paper for r in _records())


def test_held_out_projectiles_do_not_enter_the_registration_spread_or_the_calibration():
    # a 45 degree cone or an off-centre axis at 100 m/s is another case than the paper's cone at
    # 100 m/s: pooled with its registrations it would widen the spread (and u) by a case difference
    records = _records()
    only_paper = [r for r in records if _paper(r)]
    for case in PAPER_CASES:
        assert registration(records, case) == registration(only_paper, case), case
    assert registration_spread(records) == registration_spread(only_paper)
    assert calibrate(records) == calibrate(only_paper)


def test_a_preset_whose_held_out_runs_miss_2u_is_widened_until_they_all_lie_inside():
    """On the real store: every preset lattice's held-out runs lie within 2u of their reference
    after widen_out_of_sample, and a widened entry says from what and against which reference."""
    import math

    from pdimpact.accuracy import VALIDATION_CASES
    from pdimpact.accuracy_report import _case3, _disc, _ok, held_out_reference, ladder_levels, widen_out_of_sample

    records = _records()
    plain = calibrate(records)
    cal = widen_out_of_sample(records, calibrate(records))
    held = {(n, v, tuple(sorted(p.items()))) for n, v, p in VALIDATION_CASES}
    levels = ladder_levels(records)
    checked = 0
    for r in records:
        if r["study"].startswith("preset ") and _ok(r) and _case3(r) in held and _disc(r)[:7] in cal:
            ref = held_out_reference(levels.get(_case3(r), {}))
            if ref is None:
                continue
            u = cal[_disc(r)[:7]]["u_abs"]
            assert abs(r["velocity_drop"] - ref[0]) <= 2 * math.sqrt(u ** 2 + ref[1] ** 2) + 1e-9
            checked += 1
    assert checked >= 12  # the held-out runs of at least one preset were compared
    for k, c in cal.items():
        if "widened" in c:
            assert c["u_abs"] > plain[k]["u_abs"] == c["widened"]["from"] and "widened" in c["source"]
        else:
            assert c == plain[k]  # a lattice that covers its held-out cases keeps its fitted u


def test_a_paper_case_with_two_ladder_levels_is_compared_with_its_converged_drop():
    """The reference of a paper case is the reference ladder's finest ensemble mean once two levels
    are stored (not one shifted run, whose registration scatter would be counted as error), and no
    lattice's calibration counts the members of that mean among its runs (they would be measured
    against their own mean: fine's 5-layer members, 0.00-0.12 m/s from it)."""
    from pdimpact.accuracy import load
    from pdimpact.accuracy_report import ladder_levels, reference

    records = list(load(STORE).values())
    ref = reference(records)
    levels = ladder_levels(records)
    converged_cases = 0
    for c in PAPER_CASES:
        lv = levels.get((c[0], c[1], ()), {})
        full = sorted(k for k, v in lv.items() if len(v) >= 2)
        if len(full) >= 2:
            finest = lv[full[-1]]
            assert ref[c].record is None and ref[c].layers == full[-1], c
            assert abs(ref[c].drop - sum(finest) / len(finest)) < 1e-12, c
            converged_cases += 1
    assert converged_cases == len(PAPER_CASES)  # every paper case has its 4- and 5-layer levels stored
    cal = calibrate(records)

    def ladder_regs(layers: int) -> set:  # the same R2 registrations (lattice spacings) at every level
        return {tuple(round(x, 4) for x in r["discretisation"]["registration"]) for r in records
                if r["study"] == "reference-ladder" and r["discretisation"]["layers"] == layers}

    fine = next(c for c in cal.values() if c["layers"] == 5 and c["family"] == "centre" and c["precision"] == "mixed")
    counted = {tuple(round(x, 4) for x in reg) for reg in fine["registrations"]}
    if any(ref[c].layers == 5 for c in PAPER_CASES):  # a case whose reference is the 5-layer mean
        assert not ladder_regs(5) & counted
    else:  # every reference is the 6-layer mean: the 5-layer members are fine's runs against it
        assert ladder_regs(5) <= counted
    standard = next(c for c in cal.values() if c["layers"] == 4 and c["family"] == "centre" and c["precision"] == "mixed")
    assert len(standard["registrations"]) >= 5  # the 4-layer members are measured against the 5-layer means


def test_the_converged_drop_takes_richardson_only_where_the_levels_converge_monotonely():
    """converged(): the finest ensemble mean; u_ref the geometric tail of the steps where three
    levels' means move one way by shrinking steps, else the whole last step; with the finest
    level's std/sqrt(N) in quadrature (members chosen so each level's mean and std are exact)."""
    import math

    from pdimpact.accuracy_report import converged

    def level(mean):  # two members, std sqrt(2) * 0.1, so std^2 / N = 0.01
        return [mean - 0.1, mean + 0.1]

    assert converged({4: level(10.0)}) is None  # one level: nothing to converge from
    assert converged({4: level(10.0), 5: [9.0]}) is None  # one member is no ensemble mean
    est, u, layers = converged({4: level(10.0), 5: level(9.0)})
    assert layers == 5 and math.isclose(est, 9.0) and math.isclose(u, math.sqrt(1.0 + 0.01))
    # monotone: steps -1.0 then -0.5, ratio 1/2: the rest of the series is 0.5 (0.25 + 0.125 + ...)
    est, u, layers = converged({4: level(10.0), 5: level(9.0), 6: level(8.5)})
    assert layers == 6 and math.isclose(est, 8.5) and math.isclose(u, math.sqrt(0.5**2 + 0.01))
    # oscillating: -1.0 then +0.4: no observed order, the whole last step (not the tail 0.267)
    est, u, _ = converged({4: level(10.0), 5: level(9.0), 6: level(9.4)})
    assert math.isclose(est, 9.4) and math.isclose(u, math.sqrt(0.4**2 + 0.01))
    # growing steps: the whole last step
    _, u, _ = converged({4: level(10.0), 5: level(9.5), 6: level(8.5)})
    assert math.isclose(u, math.sqrt(1.0 + 0.01))
