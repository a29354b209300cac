"""`pdimpact validate` (pdimpact/validation.py): the verdict rules on constructed numbers, the report
built on the tiny preset with a short speed list (every section, every figure), the run store that
resumes, and bad input as one line and exit 2."""
from __future__ import annotations

import io
import json
import math
import re
from pathlib import Path

import pytest

from pdimpact import validation as V
from pdimpact.cli import main

PNG = b"\x89PNG\r\n\x1a\n"


# --- the verdict rules --------------------------------------------------------------------------

def test_a_difference_is_resolved_beyond_k_combined_uncertainties():
    band = V.K * math.sqrt(1.0**2 + 1.0**2)  # 2.83 m/s for u = 1 and 1
    assert V.resolved(10.0, 1.0, 10.0 - band - 0.01, 1.0) is True
    assert V.resolved(10.0, 1.0, 10.0 - band + 0.01, 1.0) is False
    assert V.resolved(10.0, None, 0.0, 1.0) is None  # no u: nothing can be resolved


def test_largest_holds_fails_or_is_not_resolved():
    assert V.verdict_largest("a", {"a": (20.0, 1.0), "b": (10.0, 1.0), "c": (12.0, 1.0)}) == V.HOLDS
    assert V.verdict_largest("a", {"a": (10.0, 1.0), "b": (20.0, 1.0), "c": (10.5, 1.0)}) == V.FAILS
    # clearly above one, within the band of the other: not resolved
    assert V.verdict_largest("a", {"a": (20.0, 1.0), "b": (10.0, 1.0), "c": (19.0, 1.0)}) == V.OPEN
    assert V.verdict_largest("a", {"a": (20.0, None), "b": (10.0, 1.0)}) == V.OPEN
    # the same numbers with a larger u are no longer resolved
    assert V.verdict_largest("a", {"a": (20.0, 4.0), "b": (10.0, 4.0)}) == V.OPEN


def test_nearly_equal_needs_a_band_narrower_than_the_contrast():
    vals = {"a": (10.0, 0.5), "b": (10.5, 0.5), "c": (11.0, 0.5)}  # band 1.41 m/s, no pair beyond it
    assert V.verdict_equal(vals, margin=5.0) == V.HOLDS
    assert V.verdict_equal(vals, margin=1.0) == V.OPEN  # the band could hide a 1 m/s contrast
    assert V.verdict_equal({"a": (10.0, 0.5), "b": (14.0, 0.5)}, margin=5.0) == V.FAILS
    assert V.verdict_equal({"a": (10.0, None), "b": (10.0, 0.5)}, margin=5.0) == V.OPEN


def test_failure_modes_against_the_claim():
    assert V.verdict_mode("blunt", "plug", True, True) == V.HOLDS
    assert V.verdict_mode("blunt", "plug+petals", True, True) == V.HOLDS
    assert V.verdict_mode("blunt", "petals", True, True) == V.FAILS
    assert V.verdict_mode("conical", "petals", True, True) == V.HOLDS
    assert V.verdict_mode("hemispherical", "plug+petals", True, True) == V.FAILS
    assert V.verdict_mode("hemispherical", "none", False, True) == V.OPEN  # no perforation: no mode to read
    assert V.verdict_mode("hemispherical", "petals", True, False) == V.OPEN  # undecided
    assert V.combine([V.HOLDS, V.OPEN]) == V.OPEN and V.combine([V.OPEN, V.FAILS]) == V.FAILS
    assert V.combine([V.HOLDS, V.HOLDS]) == V.HOLDS


def test_slowdown_of_a_constant_deceleration():
    # v = v0 - a (t - t_c) from contact t_c for T, then flat: 90 % of the drop a T is lost at 0.9 T
    v0, a, t_c, T, dt = 100.0, 0.5e6, 10e-6, 20e-6, 0.25e-6  # m/s, m/s^2, s, s, s
    n = 240
    t = [k * dt for k in range(n)]
    v = [v0 - a * min(max(x - t_c, 0.0), T) for x in t]
    drop = a * T
    sd = V.slowdown(t, v, v0, drop, 1.0, t_c)
    assert sd["tau"] == pytest.approx(0.9 * T, rel=1e-9)  # linear between rows: exact for a linear history
    assert sd["decel"] == pytest.approx(a, rel=1e-9)
    u_tau = dt / (2 * math.sqrt(3))
    assert sd["tau_u"] == pytest.approx(u_tau)
    assert sd["decel_u"] == pytest.approx(a * math.hypot(1.0 / drop, u_tau / (0.9 * T)))
    assert V.slowdown(t, v, v0, drop, 1.0, None)["tau"] is None  # never touched


def test_a_limit_outside_the_grid_is_looked_for_below_or_above():
    from engine.sweep import outside

    every = {"v50": None, "shots": 3, "perforating_shots": 3}
    none = {"v50": None, "shots": 3, "perforating_shots": 0}
    assert outside(every, [30.0, 40.0, 50.0], 400.0) == [15.0]
    assert outside(none, [30.0, 40.0, 50.0], 400.0) == [100.0]
    assert outside(none, [30.0, 40.0, 250.0], 400.0) == [400.0]  # not past the scene's speed limit
    assert outside(none, [30.0, 400.0], 400.0) == []  # the limit was run already
    assert outside({"v50": 35.0, "shots": 3, "perforating_shots": 2}, [30.0, 40.0], 400.0) == []
    assert outside(every, [30.0, 40.0], 400.0, bottom=20.0) == [20.0]  # not below the slowest accepted impact


def test_the_registrations_own_bracket_leaves_the_single_runs_out():
    curve = [{"impact_velocity": 38.75, "members": 1, "perforated_members": 0},  # the single runs' lattice
             {"impact_velocity": 34.4, "members": 4, "perforated_members": 0},
             {"impact_velocity": 37.0, "members": 4, "perforated_members": 2},
             {"impact_velocity": 39.4, "members": 4, "perforated_members": 4},
             {"impact_velocity": 45.0, "members": 1, "perforated_members": 1}]
    assert V.registration_bracket(curve) == (34.4, 39.4)
    assert V.registration_bracket(curve[:1] + curve[-1:]) == (None, None)


def _case(drop, u, decel, decel_u, mode, perforated=True):
    return {"drop": drop, "u": u, "decel": decel, "decel_u": decel_u, "mode": mode, "perforated": perforated,
            "decided": True}


def test_the_four_findings_from_constructed_cases():
    cases = {("hemispherical", 100.0): _case(20.0, 1.0, 1e5, 1e4, "petals"),
             ("conical", 100.0): _case(12.0, 1.0, 0.8e5, 1e4, "petals"),
             ("blunt", 100.0): _case(13.0, 1.0, 5e5, 1e4, "plug"),
             ("hemispherical", 180.0): _case(9.0, 1.0, 2e5, 1e4, "petals"),
             ("conical", 180.0): _case(9.5, 1.0, 1.5e5, 1e4, "petals"),
             ("blunt", 180.0): _case(10.0, 1.0, 9e5, 1e4, "plug")}
    got = {d["finding"]: d["verdict"] for d in V.verdicts(cases)}
    # (c): band 2.83 m/s < the 100 m/s contrast of 8 m/s and no pair at 180 beyond it
    assert got == {"a": V.HOLDS, "b": V.HOLDS, "c": V.HOLDS, "d": V.HOLDS}
    cases[("conical", 180.0)] = _case(16.0, 1.0, 1.5e5, 1e4, "plug")
    cases[("hemispherical", 100.0)] = _case(13.5, 1.0, 1e5, 1e4, "petals")
    cases[("blunt", 180.0)] = _case(10.0, 1.0, 1e5, 1e4, "plug")  # slower than the hemispherical 2e5 beyond u
    got = {d["finding"]: d["verdict"] for d in V.verdicts(cases)}
    assert got == {"a": V.FAILS, "b": V.OPEN, "c": V.FAILS, "d": V.FAILS}


# --- the report on the tiny plate --------------------------------------------------------------

# one refinement run (the hemispherical nose's bisection) and one registration point per nose: the test's
# time (about 60 s on 2 cores), not the physics
TINY = dict(preset="tiny", velocities=["30"], refine_budget=1, near_limit_members=2, near_limit_points=1)


@pytest.fixture(scope="module")
def tiny_report(tmp_path_factory):
    """The report on tiny at 30 m/s (plus the paper's 100 and 180), one bisection round and an ensemble
    of 2 registrations at each nose's V50 estimate (about 30-60 s on 2 cores)."""
    out = tmp_path_factory.mktemp("validation")
    study = V.validate(V.Options(out=out, log=io.StringIO(), **TINY))  # type: ignore[arg-type]
    return out, study


def test_the_report_has_every_section_and_figure(tiny_report):
    out, study = tiny_report
    text = (out / "validation.md").read_text()
    for head in ("## The run", "## 1. Velocity histories", "## 2. Damage", "## 3. Ballistic curves",
                 "## 4. Absorbed energy", "## 5. Failure mode per case", "## 6. Verdicts", "## 7. Discretisation"):
        assert head in text, head
    links = re.findall(r"\]\((validation/[^)]+\.png)\)", text)
    assert {"validation/velocity.png", "validation/damage_hemispherical.png", "validation/ballistic_curve.png",
            "validation/energy.png", "validation/damage_all.png"} <= set(links)
    for link in links:
        assert (out / link).read_bytes()[:8] == PNG, link
    verdict_rows = [line for line in text.splitlines() if re.match(r"\| \([abcd]\) ", line)]
    assert len(verdict_rows) == 4
    for line in verdict_rows:
        assert any(f"**{v}**" in line for v in (V.HOLDS, V.FAILS, V.OPEN)), line
    # the numbers are the stored runs': the hemispherical 100 m/s drop as the store has it
    s = study["paper"][("hemispherical", 100.0)]["summary"]
    assert f"| hemispherical 100 | {s['outcome']}" in text and f"{s['velocity_drop']:.2f} ±" in text
    assert "NOT the paper's plate" in text and "wall up to writing this file" in text
    # the sweep ran the grid, the paper's speeds, one bisection round (3 runs) and 2 registrations per nose
    for nose in V.NOSES:
        curve = study["noses"][nose]["curve"]
        speeds = [p["impact_velocity"] for p in curve]
        assert {30.0, 100.0, 180.0} <= set(speeds)
        added = study["noses"][nose]["refinement"]["added"]
        assert set(added) <= set(speeds) and not set(added) & {30.0, 100.0, 180.0}
        for v in study["near_limit"].get(nose, []):  # the registrations are one point of 2 shots there
            assert [p["members"] for p in curve if p["impact_velocity"] == v] == [2]
    refined = sum(len(study["noses"][n]["refinement"]["added"]) for n in V.NOSES)
    assert 1 <= refined <= TINY["refine_budget"]
    assert study["near_limit"], "no nose had a V50 estimate to run the registrations at"
    lines = [json.loads(x) for x in V.store_path(out).read_text().splitlines()]
    assert len(lines) == study["new_runs"] == len({r["physics_hash"] for r in lines})
    assert study["new_runs"] == 9 + refined + 2 * sum(len(v) for v in study["near_limit"].values())
    assert all(r["damage_map"] is not None for r in lines if r["impact_velocity"] in V.PAPER_SPEEDS
               and r["registration"] == [0.0, 0.0])


def test_a_second_call_reuses_the_store(tiny_report):
    out, first = tiny_report
    again = V.validate(V.Options(out=out, log=io.StringIO(), **TINY))  # type: ignore[arg-type]
    assert again["new_runs"] == 0
    assert again["reused_runs"] == first["new_runs"]
    assert [d["verdict"] for d in again["verdicts"]] == [d["verdict"] for d in first["verdicts"]]
    # a record of another engine version is not reused
    other = out / "older"
    V.store_path(other).parent.mkdir(parents=True)
    recs = [json.loads(x) for x in V.store_path(out).read_text().splitlines()]
    V.store_path(other).write_text("".join(json.dumps({**r, "engine_version": "0.0.0"}) + "\n" for r in recs))
    assert V.load_store(V.store_path(other)) == {}


# --- bad input ------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv, flag", [
    (["--preset", "huge"], "--preset"),
    (["--velocities", "50:10:5"], "--velocities"),
    (["--velocities", "fast"], "--velocities"),
    (["--velocities", "5000"], "--velocities"),  # above the scene's speed limit (dx/4 per step)
    (["--workers", "0"], "--workers"),
    (["--near-limit-ensemble", "1"], "--near-limit-ensemble"),
    (["--tolerance", "0"], "--tolerance"),
])
def test_bad_input_is_one_line_and_exit_2(argv, flag, capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_:
        main(["validate", "--out", str(tmp_path), *argv])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("pdimpact: error:") and flag in err, err
    assert not (tmp_path / "validation.md").exists()
    assert not Path(V.store_path(tmp_path)).exists()


def test_a_reused_run_states_today_s_calibrated_u_not_the_one_it_ran_with():
    """The report reads each stored run's u from engine/calibration.json as it is now (a calibration
    widened since moves every reused run's u); the store keeps what the run said."""
    import json
    from pathlib import Path

    from engine import preset
    from engine.uncertainty import calibration
    from pdimpact.accuracy import physics_hash
    from pdimpact.validation import current_u

    store = Path(__file__).resolve().parents[2] / "docs" / "validation" / "runs.jsonl"
    scene = preset("coarse", nose="hemispherical", impact_velocity=100.0)
    rec = next(r for r in map(json.loads, store.read_text().splitlines()) if r["physics_hash"] == physics_hash(scene))
    old = {**rec, "summary": {**rec["summary"], "residual_velocity_uncertainty": 1.0, "uncertainty_method": "then"}}
    now = current_u(old, scene)
    assert now["summary"]["residual_velocity_uncertainty"] == calibration(scene).u_abs != 1.0
    assert now["summary"]["uncertainty_method"].startswith("calibrated")
    assert old["summary"]["residual_velocity_uncertainty"] == 1.0  # the stored record is not changed
    assert current_u(now, scene) is now  # already current: returned as it is
