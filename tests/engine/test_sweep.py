"""`pdimpact sweep` (engine/sweep.py): the speeds it parses, the input it refuses (exit 2, one line
naming the flag and what is allowed), where refinement adds speeds, and one end-to-end sweep of two
noses x three speeds on the tiny plate with a refinement step, its JSON, CSV and PNG."""
import csv
import json
import subprocess
import sys

import pytest

from engine.sweep import MAX_SWEEP_MEMBERS, SweepError, parse_velocities, propose
from pdimpact.cli import main


def test_velocities_from_ranges_and_lists():
    assert parse_velocities(["30:60:10"]) == [30.0, 40.0, 50.0, 60.0]  # both ends included
    assert parse_velocities(["30:55:10", "35,37", "40"]) == [30.0, 35.0, 37.0, 40.0, 50.0]  # merged, no repeats
    assert parse_velocities(["0.1:0.3:0.1"]) == [0.1, 0.2, 0.3]  # no lost end to rounding


@pytest.mark.parametrize("spec,needle", [
    ("60:30:10", "empty range"), ("30:60:0", "step must be > 0"), ("30:60:-5", "step must be > 0"),
    ("fast", "is not a number"), ("30:60", "A:B:STEP"), (",", "empty list"), ("nan", "finite"),
    # a step so small that the count overflows (once an OverflowError: a 500 over HTTP, a traceback here)
    ("30:40:1e-320", "holds over"), ("30:40:5e-324", "holds over"), ("30:1e308:1e-308", "holds over"),
])
def test_bad_velocities_name_the_flag(spec, needle):
    with pytest.raises(SweepError, match=needle) as e:
        parse_velocities([spec])
    assert e.value.flag == "--velocities" and str(e.value).startswith("--velocities: ")


@pytest.mark.parametrize("args,needles", [
    (["--nose", "hemispherical", "--velocities", "60:30:10"], ["--velocities", "empty range"]),
    (["--nose", "hemispherical", "--velocities", "30,5000"], ["--velocities", "5000 m/s", "allowed range 0.5 <= v <="]),
    # tiny: the nose must advance one spacing (0.5 mm) before the 1 ms cap
    (["--nose", "hemispherical", "--velocities", "0.3,30"], ["--velocities", "0.3 m/s", "allowed range 0.5 <= v <="]),
    (["--nose", "ogive", "--velocities", "30"], ["--nose", "invalid choice", "hemispherical"]),
    (["--velocities", "30"], ["--nose"]),
    (["--nose", "blunt"], ["--velocities"]),
    (["--nose", "blunt", "--velocities", "30", "--ensemble", "65"], ["--ensemble", "2 to 64"]),
    (["--nose", "blunt", "--velocities", "30", "--workers", "0"], ["--workers", "at least 1"]),
    (["--nose", "blunt", "--nose", "conical", "--velocities", "30:200:1", "--ensemble", "8"],
     ["--velocities", f"cap of {MAX_SWEEP_MEMBERS} runs", "2736 runs"]),
    (["--nose", "blunt", "--velocities", "30", "--refine-limit", "--tolerance", "0"], ["--tolerance", "> 0"]),
    # a refinement's knobs without it were ignored silently (HTTP says 422)
    (["--nose", "blunt", "--velocities", "30", "--tolerance", "0.5"], ["--tolerance", "only with --refine-limit"]),
    (["--nose", "blunt", "--velocities", "30", "--budget", "3"], ["--budget", "only with --refine-limit"]),
    (["--nose", "blunt", "--velocities", "30", "--scene", "/"], ["--scene", "cannot read /"]),
])
def test_bad_sweep_input_exits_2_with_one_line(capsys, args, needles):
    with pytest.raises(SystemExit) as e:
        main(["sweep", "--preset", "tiny", *args])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    for needle in needles:
        assert needle in err[0], err[0]


def test_refinement_bisects_a_separated_bracket_and_closes_in_on_an_estimate():
    sep = {"v50": 45.0, "interval": [30.0, 60.0], "method": "bracket (separated)"}
    assert propose(sep, [30.0, 60.0], 200.0) == [45.0]
    ml = {"v50": 47.1234, "interval": [40.0, 52.0], "method": "probit maximum likelihood, ..."}
    assert propose(ml, [30.0, 40.0, 50.0, 60.0], 200.0) == [47.123]
    # the estimate already run: halfway to its tested neighbours on each side
    assert propose(ml, [30.0, 40.0, 47.123, 50.0], 200.0) == pytest.approx([43.5615, 48.5615], abs=1e-3)  # to 1 mm/s
    # nothing outside the scene's speed limit, nothing where V50 is not bracketed
    assert propose(sep, [30.0, 60.0], 44.0) == [37.5]  # the estimate is above it: halfway below it
    assert propose({"v50": None, "interval": [None, 30.0], "method": "bound"}, [30.0], 200.0) == []


def test_sweep_end_to_end_on_the_tiny_plate(tmp_path):
    out = tmp_path / "sweep"
    p = subprocess.run([sys.executable, "-m", "pdimpact.cli", "sweep", "--nose", "hemispherical", "--nose", "blunt",
                        "--velocities", "30,60", "--velocities", "150", "--preset", "tiny", "--json", "--out", str(out),
                        "--refine-limit", "--budget", "2", "--workers", "2"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert "sweep: " in p.stderr and "runs done" in p.stderr  # progress on stderr, the document alone on stdout
    assert set(doc["noses"]) == {"hemispherical", "blunt"} and doc["members_per_point"] == 1
    added = 0
    for nose, nd in doc["noses"].items():
        curve = nd["curve"]
        speeds = [pt["impact_velocity"] for pt in curve]
        assert speeds == sorted(speeds) and {30.0, 60.0, 150.0} <= set(speeds)
        for pt in curve:
            lo, hi = pt["perforation_interval"]
            assert lo <= pt["perforation_probability"] <= hi and pt["decided"]
            assert (pt["residual_velocity"] > 0) == (pt["perforated_members"] > 0)
            # absorbed energy: the projectile's kinetic energy lost, J (M = 30 g)
            if pt["perforated_members"]:
                assert pt["energy_absorbed"] == pytest.approx(
                    0.5 * 0.03 * (pt["impact_velocity"] ** 2 - pt["residual_velocity"] ** 2), rel=1e-12)
        by_speed = {pt["impact_velocity"]: pt for pt in curve}
        # tiny: 30 m/s stops both noses, 60 and 150 m/s go through (docs/results.md, near the limit)
        assert by_speed[30.0]["perforated_members"] == 0 and by_speed[150.0]["perforated_members"] == 1
        lim = nd["ballistic_limit"]
        br = lim["bracket"]
        stopped = [v for v in speeds if by_speed[v]["perforated_members"] == 0]
        through = [v for v in speeds if by_speed[v]["perforated_members"] == by_speed[v]["members"]]
        assert br["highest_without_perforation"] == max(stopped) and br["lowest_all_perforated"] == min(through)
        lo, hi = lim["interval"]  # single shots a side bound little: a side may stay open (None)
        assert (lo is None or lo <= lim["v50"]) and (hi is None or lim["v50"] <= hi)
        assert lim["unit"] == "m/s" and lim["shots"] == len(curve)
        # refinement adds speeds inside the first bracket only
        for step in nd["refinement"]["added"]:
            assert 30.0 < step["added"] < 60.0
        added += len(nd["refinement"]["added"])
        ri = nd["recht_ipson"]
        assert ri["fitted"] and ri["v_bl"] < min(v for v in speeds if by_speed[v]["perforated_members"])
        assert ri["a_u"] > 0 and ri["v_bl_u"] > 0 and len(ri["residuals"]) == ri["points"]
        assert nd["limit_agreement"]["compared"]
        assert [e["impact_velocity"] for e in nd["energy_absorbed"]] == speeds
        assert by_speed[150.0]["failure_mode"] in (("plug", "plug+petals") if nose == "blunt" else ("petals", "plug+petals"))
    assert 1 <= added <= 2 and doc["runs"] == 6 + added  # the budget: 2 runs
    rows = list(csv.DictReader(open(out / "curve.csv")))
    assert len(rows) == 6 + added and {r["nose"] for r in rows} == {"hemispherical", "blunt"}
    assert (out / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_analyse_and_files_of_points_that_overlap(tmp_path):
    # points as the runner makes them, with both outcomes at 40 and 45 m/s: a probit estimate exists
    from engine.sweep import analyse, curve_rows, write_csv, write_png

    def point(v, n, k, vr, u):
        return {"impact_velocity": v, "members": n, "perforated_members": k, "perforation_probability": k / n,
                "perforation_interval": [0.0, 1.0], "outcome": "mixed" if 0 < k < n else "perforated" if k else "rebounded",
                "residual_velocity": vr, "residual_velocity_uncertainty": u, "decided": True,
                "energy_absorbed": 0.5 * 0.03 * (v**2 - vr**2), "energy_absorbed_uncertainty": None,
                "energy_basis": "-", "failure_mode": "petals" if k else "none", "plug_mass": 0.0, "petals": 4,
                "hole_diameter": 0.0}
    pts = [point(35.0, 4, 0, 0.0, None), point(40.0, 4, 1, 8.0, 2.0), point(45.0, 4, 3, 15.0, 2.0),
           point(50.0, 4, 4, 24.0, 1.0), point(60.0, 4, 4, 38.0, 1.0), point(80.0, 4, 4, 62.0, 1.0)]
    nd = analyse("conical", pts, 0.03)
    lim = nd["ballistic_limit"]
    assert lim["method"].startswith("probit maximum likelihood") and 40.0 < lim["v50"] < 45.0
    assert lim["interval"][0] < lim["v50"] < lim["interval"][1] and lim["shots"] == 24
    assert nd["recht_ipson"]["fitted"] and nd["recht_ipson"]["points"] == 5  # the points with a perforation
    doc = {"preset": "tiny", "members_per_point": 4, "noses": {"conical": nd}}
    write_csv(doc, str(tmp_path / "c.csv"))
    write_png(doc, str(tmp_path / "c.png"))
    rows = curve_rows(doc)
    assert len(rows) == 6 and rows[0]["fit_residual_velocity"] == 0.0  # below v_bl the fit is 0
    assert (tmp_path / "c.png").stat().st_size > 10_000 and len((tmp_path / "c.csv").read_text().splitlines()) == 7


def test_an_ensemble_point_counts_every_member_as_a_shot():
    # two registrations of tiny hemispherical 150 m/s, run here one after the other (workers=1)
    from engine import preset
    from engine.sweep import Plan, run_sweep

    doc = run_sweep(Plan(base=preset("tiny"), noses=["hemispherical"], speeds=[150.0], members=2, workers=1))
    nd = doc["noses"]["hemispherical"]
    (pt,) = nd["curve"]
    assert doc["runs"] == 2 and pt["members"] == 2 and pt["perforated_members"] == 2 and pt["undecided_members"] == 0
    assert pt["perforation_probability"] == 1.0 and nd["ballistic_limit"]["shots"] == 2
    # every shot perforated: no estimate, and 2 shots bound nothing at 95 % (2 x 2 log 2 < 3.841)
    assert nd["ballistic_limit"]["v50"] is None and nd["ballistic_limit"]["interval"] == [None, None]
    # full-plate members: the failure block counts petals without mirrors
    assert pt["petals_counted_on"] == "full model" and pt["failure_mode"] in ("petals", "plug+petals")
    assert not any("mirrored" in w for w in doc["warnings"])
    # V50 is the lattice's: the sweep names its dx and horizon (tiny: 0.5 mm, 3.015 dx) and says its
    # interval leaves the discretisation's error out
    (lattice,) = [w for w in doc["warnings"] if w.startswith("V50, its interval and v_bl are this discretisation's")]
    assert "dx 0.5 mm, horizon 1.51 mm" in lattice and "not the lattice's error" in lattice


def test_a_run_stopped_by_a_guard_is_no_shot_and_the_sweep_keeps_the_others():
    # tiny hemispherical: the rebound at 40 m/s closes its ledger to ~2.4e-3, the perforation at
    # 150 m/s to ~4.6e-4; a 1e-3 guard stops the first only. The sweep once lost every finished run.
    from engine import preset
    from engine.sweep import Plan, run_sweep

    base = preset("tiny", numerics={"max_energy_error": 1e-3})
    doc = run_sweep(Plan(base=base, noses=["hemispherical"], speeds=[40.0, 150.0], workers=1))
    (failed,) = doc["failed_runs"]
    assert failed["nose"] == "hemispherical" and failed["impact_velocity"] == 40.0
    assert "energy balance error" in failed["error"] and "max_energy_error = 0.001" in failed["error"]
    curve = doc["noses"]["hemispherical"]["curve"]
    assert [p["impact_velocity"] for p in curve] == [150.0] and curve[0]["perforated_members"] == 1
    assert doc["noses"]["hemispherical"]["ballistic_limit"]["shots"] == 1
    assert any(w.startswith("1 run(s) stopped by a guard are no shots") and "40 m/s" in w for w in doc["warnings"])


def test_run_many_hands_back_a_guard_stop_when_asked_in_worker_processes():
    from engine import SimulationError, preset
    from engine.ensemble_pool import run_many

    scenes = [preset("tiny", nose="hemispherical", impact_velocity=v, numerics={"max_energy_error": 1e-3})
              for v in (40.0, 150.0)]
    failed: list = []
    results = run_many(scenes, workers=2, failed=failed)
    assert results[0] is None and results[1].outcome == "perforated"
    assert [k for k, _ in failed] == [0] and "energy balance error" in failed[0][1]
    with pytest.raises(SimulationError):  # not asked: raised as before
        run_many(scenes[:1], workers=1)


def test_a_point_with_a_member_undecided_is_no_point_of_the_residual_velocity_fit():
    # a 45 m/s point of two runs: a slow perforation (hemispherical 50 m/s) and a run undecided at a
    # 60 us cap (conical 60 m/s, still moving at over 30 m/s): its residual velocity is that upper
    # bound, which once entered the Recht-Ipson fit weighted as its most precise point (u floor 1 m/s)
    from engine import preset, simulate
    from engine.sweep import Plan, document

    slow = simulate(preset("tiny", nose="hemispherical", impact_velocity=50.0, numerics={"threads": 1})).summary()
    open_ = simulate(preset("tiny", nose="conical", impact_velocity=60.0,
                            numerics={"max_time": 60e-6, "threads": 1})).summary()
    fast = [simulate(preset("tiny", nose="hemispherical", impact_velocity=v, numerics={"threads": 1})).summary()
            for v in (100.0, 150.0)]
    assert slow["perforated"] and not open_["decided"] and all(f["perforated"] for f in fast)  # the case under test
    plan = Plan(base=preset("tiny"), noses=["hemispherical"], speeds=[45.0, 100.0, 150.0])
    doc = document(plan, {("hemispherical", 45.0): [slow, open_], ("hemispherical", 100.0): [fast[0]],
                          ("hemispherical", 150.0): [fast[1]]}, 4, 0.0)
    nd = doc["noses"]["hemispherical"]
    p45 = nd["curve"][0]
    assert not p45["decided"] and p45["outcome"] == "undecided" and p45["perforated_members"] == 1
    assert p45["residual_velocity"] == abs(open_["residual_velocity"]) and p45["residual_velocity_uncertainty"] is None
    assert p45["energy_basis"].startswith("undecided") and "lower bound" in p45["energy_basis"]
    ri = nd["recht_ipson"]
    assert ri["points"] == 2 and ri["residual_points"] == [100.0, 150.0]


def test_a_sweep_whose_every_run_a_guard_stopped_prints_its_document_and_exits_1(capsys):
    # it once exited 0 with an empty curve: a script took that as a measurement
    code = main(["sweep", "--preset", "tiny", "--nose", "hemispherical", "--velocities", "40", "--workers", "1",
                 "--set", "numerics.max_energy_error=1e-3", "--json"])
    out, err = capsys.readouterr()
    doc = json.loads(out)
    assert code == 1 and len(doc["failed_runs"]) == 1 and doc["noses"]["hemispherical"]["curve"] == []
    last = err.strip().splitlines()[-1]
    assert last.startswith("pdimpact: every run of the sweep was stopped by a guard") and "40 m/s" in last


def test_runs_the_drift_guard_stopped_are_named_as_a_possible_bias_not_only_as_no_shots():
    # the energy guard's stop is numerical; the drift guard's depends on how far the run flies, so
    # dropping those runs can bias V50: the document says so, naming the speeds
    from engine import preset
    from engine.errors import DRIFTED
    from engine.sweep import Plan, document

    plan = Plan(base=preset("tiny"), noses=["hemispherical"], speeds=[40.0, 60.0])
    energy = {"nose": "hemispherical", "impact_velocity": 40.0, "registration": [0.0, 0.0],
              "error": "energy balance error 0.02 over numerics.max_energy_error = 0.01 at step 9 (t = 1 us): ..."}
    doc = document(plan, {("hemispherical", 40.0): [], ("hemispherical", 60.0): []}, 2, 0.0, failed=[energy])
    assert not any("drift guard" in w for w in doc["warnings"])
    drift = {**energy, "impact_velocity": 60.0, "error": f"{DRIFTED} to x = 9 mm at step 9 (t = 1 us): ..."}
    doc = document(plan, {("hemispherical", 40.0): [], ("hemispherical", 60.0): []}, 2, 0.0, failed=[energy, drift])
    (w,) = [w for w in doc["warnings"] if "drift guard" in w]
    assert w.startswith("1 speed(s) lost runs to the drift guard (60 m/s)") and "bias V50" in w
