"""The CLI contract (docs/results.md): JSON keys, exit code 2 with one line for bad arguments."""
import json
import subprocess
import sys

import pytest

from engine.scene import Scene

CONTRACT_KEYS = {"nose", "impact_velocity", "residual_velocity", "perforated", "outcome", "n_points", "n_bonds",
                 "n_steps", "dt", "simulated_time", "wall_time_s", "bond_updates_per_s", "energy_balance_error",
                 "max_damage", "preset", "dx", "engine_version", "scene_hash",
                 # the trust issue's keys
                 "decided", "velocity_drop", "residual_velocity_uncertainty", "uncertainty_method",
                 "energy_balance_error_max", "first_contact_time", "last_contact_time",
                 # this project's additions
                 "decided_time", "discretisation", "warnings",
                 # the honest-uncertainty issue's
                 "rebound_velocity", "outcome_confidence", "footprint_damage",
                 # the ballistics issue's
                 "failure"}


def run(*args):
    return subprocess.run([sys.executable, "-m", "pdimpact.cli", *args], capture_output=True, text=True,
                          timeout=300)


def test_simulate_json_has_exactly_the_contract_keys(tmp_path):
    out = tmp_path / "r.h5"
    p = run("simulate", "--nose", "hemispherical", "--velocity", "150", "--preset", "tiny", "--json",
            "--out", str(out))
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert set(d) == CONTRACT_KEYS
    assert d["nose"] == "hemispherical" and d["impact_velocity"] == 150.0 and d["preset"] == "tiny"
    assert d["outcome"] in ("perforated", "embedded", "rebounded") and d["perforated"] == (d["outcome"] == "perforated")
    assert d["residual_velocity"] >= 0 and 0 <= d["max_damage"] <= 1
    assert out.exists() and out.with_suffix(".xdmf").exists()


@pytest.mark.parametrize("args,needle", [
    (["simulate", "--nose", "ogive", "--velocity", "100"], "--nose"),
    (["simulate", "--nose", "conical", "--velocity", "fast"], "--velocity"),
    (["simulate", "--nose", "conical", "--velocity", "-1", "--preset", "tiny"], "projectile.impact_velocity"),
    (["simulate", "--nose", "conical", "--velocity", "100", "--preset", "tiny", "--set", "numerics.dx=0.0003"],
     "numerics.dx"),
    (["simulate", "--nose", "conical", "--velocity", "100", "--preset", "tiny", "--set", "plate.colour=red"],
     "plate.colour"),
    (["simulate", "--nose", "conical", "--velocity", "100", "--preset", "tiny", "--set", "numerics.dt=1e-5"],
     "numerics.dt"),
    (["simulate", "--nose", "conical", "--velocity", "150", "--preset", "tiny", "--set", "numerics.dt=1e-15"],
     "numerics.dt (1e-15 s) is below 0.05 x the stable bound"),
    (["simulate", "--scene", "/nonexistent.json"], "--scene"),
    # too slow for the lattice: tiny's nose must advance dx = 0.5 mm before its 1 ms cap, so 0.5 m/s;
    # 1e-300 m/s once ended in the energy guard (E0 underflows to 0) with advice about the time step
    (["simulate", "--nose", "conical", "--velocity", "1e-300", "--preset", "tiny"],
     "projectile.impact_velocity (1e-300 m/s) moves the nose less than one lattice spacing"),
    (["simulate", "--nose", "conical", "--velocity", "0.3", "--preset", "tiny", "--ensemble", "2"],
     "use at least 0.5 m/s"),
    # NaN and inf are no numbers: they once got a range message ("less than or equal to 10")
    (["simulate", "--preset", "tiny", "--velocity", "nan"], "projectile.impact_velocity: Input should be a finite number"),
    (["simulate", "--preset", "tiny", "--set", "projectile.mass=inf"], "projectile.mass: Input should be a finite number"),
    # the footprint over the clamped rim: contact with the clamp is not modelled, so it is refused
    (["simulate", "--preset", "tiny", "--velocity", "100", "--set", "plate.span_diameter=0.014", "--set",
      "projectile.axis_x=0.005"], "projectile.axis_x/axis_y (0.005, 0 m) with projectile.diameter"),
    # an oblique impact whose lateral drift reaches the clamp of the tiny preset's 20 mm span
    (["simulate", "--preset", "tiny", "--set", "projectile.obliquity_deg=30"],
     "projectile.obliquity_deg (30 deg) with projectile.axis_x/axis_y (0, 0 m): the projectile drifts"),
    (["simulate", "--preset", "coarse", "--set", "projectile.obliquity_deg=30", "--set", "numerics.symmetry=quarter"],
     "numerics.symmetry 'quarter' with projectile.obliquity_deg = 30"),
    (["simulate", "--preset", "coarse", "--set", "projectile.obliquity_deg=75"], "projectile.obliquity_deg"),
    # the .xdmf sidecar would be written over the fields it points at
    (["simulate", "--nose", "conical", "--velocity", "150", "--preset", "tiny", "--out", "/tmp/run.XDMF"],
     "name the HDF5 file"),
])
def test_bad_arguments_exit_2_with_one_line(args, needle):
    p = run(*args)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], p.stderr
    assert "Traceback" not in p.stderr


def test_an_obliquity_set_on_the_command_line_reaches_the_scene():
    p = run("scene", "--preset", "coarse", "--set", "projectile.obliquity_deg=30")
    assert p.returncode == 0, p.stderr
    assert Scene.model_validate(json.loads(p.stdout)).projectile.obliquity_deg == 30.0


def test_scene_prints_a_scene_that_reads_back(tmp_path):
    p = run("scene", "--preset", "tiny", "--set", "material.bond_law=brittle")
    assert p.returncode == 0
    scene = Scene.model_validate(json.loads(p.stdout))
    assert scene.material.bond_law == "brittle" and scene.preset == "tiny"
    f = tmp_path / "s.json"
    f.write_text(p.stdout)
    p2 = run("scene", "--scene", str(f))
    assert Scene.model_validate(json.loads(p2.stdout)).scene_hash() == scene.scene_hash()


BENCH_KEYS = {"bond_updates_per_s", "points_steps_per_s", "ns_per_bond_update", "bytes_per_bond", "n_points",
              "n_bonds", "threads", "compile_s", "cached_start_s"}


def test_bench_json_reports_the_issue_keys_from_its_fastest_repeat():
    p = run("bench", "--json", "--preset", "tiny", "--steps", "20", "--repeats", "2", "--no-lammps")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert BENCH_KEYS <= set(d)
    assert len(d["ms_per_step_repeats"]) == 2 and d["ms_per_step"] == min(d["ms_per_step_repeats"])
    # the figures are one measurement seen three ways
    assert d["bond_updates_per_s"] == pytest.approx(d["n_bonds"] * 1e3 / d["ms_per_step"], rel=1e-12)
    assert d["ns_per_bond_update"] == pytest.approx(1e9 / d["bond_updates_per_s"], rel=1e-12)
    assert d["precision"] == "mixed" and 4.0 < d["bytes_per_bond"] < 8.0  # float32 weight + float64 sp per pair
    assert d["cached_start_s"] < d["compile_s"]
    assert "lammps" not in d


def test_an_ensembles_text_states_the_perforated_members_mean_and_what_narrows_it():
    # tiny hemispherical at 41 m/s with a 0.6 ms cap: two members perforate, two are still moving at the
    # cap. The mean of the perforated members once printed the upper bound (the fastest speed at the cap)
    import re

    out = run("simulate", "--preset", "tiny", "--velocity", "41", "--ensemble", "4", "--workers", "2",
              "--set", "numerics.max_time=0.0006").stdout
    m = re.search(r"ensemble of 4 lattice registrations: (\d) perforated .*, (\d) undecided at the cap", out)
    assert m and int(m[1]) == 2 and int(m[2]) == 2, out  # the case under test
    mean, lo, hi = map(float, re.search(r"perforated members: mean ([\d.]+) m/s, .*range ([\d.]+) to ([\d.]+)", out).groups())
    assert lo < hi and mean == pytest.approx(0.5 * (lo + hi), abs=0.01)  # two members: the midpoint, to print
    assert "so the ensemble's outcome is open" in out and "members disagree" not in out
    # conical 40 m/s: four rebounds that came close. An ensemble is the advice taken: it says more members
    first = run("simulate", "--preset", "tiny", "--nose", "conical", "--velocity", "40", "--ensemble", "4",
                "--workers", "2").stdout.splitlines()[0]
    assert "rebounded" in first and first.endswith("OUTCOME UNCERTAIN: more members narrow it."), first


@pytest.fixture
def awkward(tmp_path):
    """A regular file, a folder, a deeply nested JSON file and a non-UTF-8 one."""
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir").mkdir()
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    (tmp_path / "latin.json").write_bytes(b"\xff\xfe{")
    return tmp_path


@pytest.mark.parametrize("args,needle", [
    # an output the run could not write at its end is refused before it runs (its answer would be lost)
    (["simulate", "--preset", "tiny", "--out", "{t}/missing/run.h5"], "the folder {t}/missing does not exist"),
    (["simulate", "--preset", "tiny", "--out", "{t}/adir"], "is a folder; name a file in it"),
    (["simulate", "--preset", "tiny", "--out", "{t}/afile/run.h5"], "{t}/afile is a file, not a folder"),
    (["simulate", "--preset", "tiny", "--ensemble", "2", "--out", "{t}/missing/run.h5"], "does not exist"),
    (["simulate", "--scene", "{t}/deep.json"], "--scene: nested too deeply"),
    (["simulate", "--scene", "{t}/latin.json"], "--scene: not a UTF-8 text file"),
    (["validate", "--preset", "tiny", "--out", "{t}/afile"], "--out {t}/afile: is a file, not a folder"),
    (["validate", "--preset", "tiny", "--out", "{t}/afile/sub"], "{t}/afile is a file, not a folder"),
    # the options are checked before the folder is made: none is left behind
    (["validate", "--preset", "tiny", "--tolerance", "0", "--out", "{t}/new/sub"], "--tolerance"),
])
def test_unusable_files_exit_2_with_one_line_before_any_run(awkward, args, needle):
    p = run(*[a.format(t=awkward) for a in args])
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and needle.format(t=awkward) in lines[0], p.stderr
    assert p.stdout == "" and sorted(x.name for x in awkward.iterdir()) == ["adir", "afile", "deep.json", "latin.json"]


def test_serve_refuses_a_data_path_that_is_a_file_in_one_line(awkward):
    p = run("serve", "--data", str(awkward / "afile"), "--port", "0")
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip().splitlines()[-1].endswith("cannot make the folder (a file, not a folder)"), p.stderr
