"""`pdimpact bench`: kernel throughput (optionally beside LAMMPS peri/pmb) and speed against error.

Speed is measured here, never in unit tests. Figures are ratios measured in one run.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import numpy as np

LAMMPS_DECK = "lammps_plate_pmb.in"  # package data: pdimpact/decks/

_FIRST_CALL = r"""
import time, sys
t0 = time.perf_counter()
from engine import preset, simulate
simulate(preset("tiny", nose="hemispherical", impact_velocity=150.0, numerics={"max_time": 2e-6}))
print(time.perf_counter() - t0)
"""


def _first_call_seconds(cache_dir: str) -> float:
    """Seconds from a fresh interpreter to the end of a 2 us tiny run (import + compile or load)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    out = subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env, capture_output=True, text=True,
                         timeout=900, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def startup_times() -> tuple[float, float]:
    """(compile_s, cached_start_s): first process with an empty Numba cache, then a second one."""
    with tempfile.TemporaryDirectory() as d:
        return _first_call_seconds(d), _first_call_seconds(d)


class StepTimer:
    """Times `steps` steps of the real time loop (contact, forces, bond law, integration) from the
    start of the impact, after a 5-step warm-up; every repeat starts again from rest, so that all
    repeats time the same steps."""

    def __init__(self, scene, steps: int):
        from engine.model import build_model

        self.scene, self.steps = scene, steps
        self.model = build_model(scene)

    def once(self) -> float:
        """Wall seconds of one timed block."""
        from engine.solver.stepper import Stepper

        run = Stepper(self.model)
        run.advance(5)
        t0 = time.perf_counter()
        run.advance(self.steps)
        return time.perf_counter() - t0

    def figures(self, walls: list[float]) -> dict:
        """The contract's figures from the fastest repeat (the least disturbed on a shared machine)."""
        import numba

        wall = min(walls)
        model, steps = self.model, self.steps
        n_bonds = model.n_bonds
        n_points = len(model.points.material)
        per_s = n_bonds * steps / wall
        slot_bytes = np.dtype(model.weight_dtype).itemsize + np.dtype(model.plastic_dtype).itemsize
        return {
            "preset": self.scene.preset, "symmetry": model.symmetry, "precision": self.scene.numerics.precision,
            "dx": self.scene.effective_dx,
            "n_points": n_points, "n_bonds": n_bonds, "steps": steps, "threads": numba.get_num_threads(),
            "wall_s": wall, "ms_per_step": 1e3 * wall / steps,
            "ms_per_step_repeats": [1e3 * w / steps for w in walls],
            "bond_updates_per_s": per_s, "points_steps_per_s": n_points * steps / wall,
            "ns_per_bond_update": 1e9 / per_s,
            # bond state held per bond (weight + plastic stretch per stencil slot); the force pass
            # streams only the weights of runs that never yielded
            "bytes_per_bond": slot_bytes * len(model.bonds.stencil_weight) / n_bonds,
        }


def lammps_command() -> list | None:
    lmp = shutil.which("lmp") or shutil.which("lmp_serial") or shutil.which("lmp_mpi")
    return [lmp] if lmp else None


def time_lammps(ranks: int, steps: int, dx: float) -> dict | None:
    """LAMMPS peri/pmb on the same plate, horizon and step count (pdimpact/decks/lammps_plate_pmb.in)."""
    lmp = lammps_command()
    deck = resources.files("pdimpact") / "decks" / LAMMPS_DECK
    if lmp is None or not deck.is_file():
        return None
    with resources.as_file(deck) as path:
        return _run_lammps(lmp, path, ranks, steps, dx)


def _run_lammps(lmp: list, deck: Path, ranks: int, steps: int, dx: float) -> dict:
    cmd = lmp + ["-in", str(deck), "-log", "none", "-var", "steps", str(steps), "-var", "dx", repr(dx)]
    if ranks > 1 and shutil.which("mpirun"):
        cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-np", str(ranks)] + cmd
    with tempfile.TemporaryDirectory() as d:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, cwd=d)
    m = re.search(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", out.stdout)
    if out.returncode != 0 or not m:
        return {"error": (out.stderr or out.stdout)[-400:]}
    loop, procs, n_steps, atoms = float(m.group(1)), int(m.group(2)), int(m.group(3)), int(m.group(4))
    return {"ranks": procs, "steps": n_steps, "atoms": atoms, "ms_per_step": 1e3 * loop / n_steps}


def run_speed(args) -> dict:
    from engine.presets import preset

    threads = args.threads
    if threads:
        import numba
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    # a quarter model needs the lattice on the mirror planes (registration 0)
    num = {"symmetry": args.symmetry,
           **({"registration": (0.0, 0.0)} if args.symmetry == "quarter" else {}),
           **({"registration": (preset(args.preset).numerics.registration[0], 0.0)} if args.symmetry == "half" else {}),
           **({"precision": args.precision} if args.precision else {}), **({"threads": threads} if threads else {})}
    scene = preset(args.preset, nose="hemispherical", impact_velocity=100.0, numerics=num)
    compile_s, cached_s = startup_times()
    timer = StepTimer(scene, args.steps)
    import numba

    ranks = numba.get_num_threads()
    walls, lams, lam_error = [], [], None
    # pdimpact and LAMMPS alternate, so that both see the same spells of a shared machine's load;
    # each keeps its fastest repeat
    for _ in range(max(1, args.repeats)):
        walls.append(timer.once())
        if not args.no_lammps and lam_error is None:
            lam = time_lammps(ranks, args.steps, scene.effective_dx)
            if lam is None or "error" in lam:  # not installed, or failed: no further tries
                lam_error = lam or {}
            else:
                lams.append(lam)
    out = timer.figures(walls)
    out.update(compile_s=compile_s, cached_start_s=cached_s)
    if lams:
        best = min(lams, key=lambda r: r["ms_per_step"])
        out["lammps"] = dict(best, ms_per_step_repeats=[r["ms_per_step"] for r in lams])
        # same lattice (full model); a quarter model solves the same plate with a quarter of it
        key = "speedup_vs_lammps" if args.symmetry == "full" else "speedup_vs_lammps_same_plate_quarter_model"
        out[key] = best["ms_per_step"] / out["ms_per_step"]
    elif lam_error:
        out["lammps"] = lam_error
    return out


# --- accuracy studies and costs ------------------------------------------------------------------

def study_runs(names: list) -> list:
    """The study points, in the order they are worth running (cheap and decisive first)."""
    from engine.ensemble import member_offsets
    from engine.presets import HALF_REGISTRATION, REGISTRATION
    from pdimpact import accuracy as A

    H = [("hemispherical", 100.0)]
    reg = list(REGISTRATION)

    def ladder(fixed_g: bool) -> list:  # the old accuracy ladder (fixed m), symmetric and shifted lattices
        out = []
        for dx in (1.0e-3, 0.5e-3, 1.0e-3 / 3, 0.25e-3, 0.2e-3):
            num, mat = A._fixed_m(dx, "centre", fixed_g)
            label = "delta-ladder, fixed G" if fixed_g else "dx-ladder, fixed m and s_u"
            out += [A.Run(label, "hemispherical", 100.0, num, mat),
                    A.Run(label, "hemispherical", 100.0, {**num, "registration": reg}, mat)]
        return out

    studies = {
        # the m-ladder at fixed delta on the symmetric lattice (4, 5, 6 layers) and the overlap family
        "m-ladder": lambda: (A.m_ladder(layers=(4,), families=("centre", "overlap"))
                             + A.m_ladder(layers=(5,), families=("centre",))
                             + A.m_ladder(cases=H, layers=(6,), families=("centre",))),
        # the same on the shifted lattice of the presets: 4 layers (standard) and 5 (fine, the reference)
        "registered": lambda: ([A.Run("registered", n, v, {**A._fixed_delta(k), "registration": reg})
                                for k in (4, 5) for n, v in A.PAPER_CASES]
                               + [A.Run("registered", n, v, {**A._fixed_delta(6), "registration": reg}) for n, v in H]),
        # the lattice's registration: R2 shifts (hemispherical 100 m/s), and the axis on a column
        "registration": lambda: ([A.Run("registration", n, v, A._fixed_delta(4), projectile={"axis_x": ox, "axis_y": oy})
                                  for n, v in H for ox, oy in member_offsets(4, 0.25e-3)]
                                 + [A.Run("registration-column", "hemispherical", 100.0, A._fixed_delta(4),
                                          projectile={"axis_x": 0.125e-3, "axis_y": 0.125e-3}),
                                    A.Run("registration-half", "hemispherical", 100.0,
                                          {**A._fixed_delta(4), "registration": list(HALF_REGISTRATION)})]),
        "velocity-scan": lambda: [A.Run("velocity scan", "hemispherical", v, A._fixed_delta(4))
                                  for v in (90.0, 95.0, 105.0, 110.0)],
        "dx-ladder": lambda: ladder(False) + ladder(True),
        "coarse": lambda: [A.Run(label, n, v, {"dx": 0.5e-3, "horizon_factor": 3.015}, mat, projectile=proj)
                           for mat in ({}, {"ultimate_stretch_horizon": A.DELTA_REF}) for n, v in A.PAPER_CASES
                           for label, proj in [("coarse-variants", {})] + [
                               ("registration", {"axis_x": ox, "axis_y": oy}) for ox, oy in member_offsets(2, 0.5e-3)]],
        "presets": lambda: A.presets(("coarse", "standard", "fine")),
        "precision": lambda: A.precision() + A.precision(
            cases=[(n, 180.0) for n in ("hemispherical", "conical", "blunt")], preset_name="coarse"),
        # the issue of honest uncertainty: registration ensembles at 4, 5, 6 layers, paper and held-out cases
        # (about a day on 2 cores: run in pieces, it resumes)
        "reference-ladder": lambda: A.reference_ladder(),
    }
    unknown = [n for n in names if n not in studies]
    if unknown:
        raise SystemExit(f"pdimpact: error: --study: unknown {', '.join(unknown)} (allowed: {', '.join(studies)})")
    out = []
    for n in names or [k for k in studies if k != "reference-ladder"]:
        out += studies[n]()
    return out


def run_accuracy(args) -> list:
    """Run what the store lacks of the chosen studies, then rebuild docs/accuracy.md, its figures and
    the engine's calibration. The whole set takes hours on 2 cores: each run is stored as it ends."""
    from pdimpact import accuracy as A
    from pdimpact.accuracy_report import write_report

    if not args.report_only:
        A.run_all(study_runs(args.study or []))
    from engine.uncertainty import CALIBRATION_FILE

    return write_report(args.out, calibration_path=CALIBRATION_FILE)


def run_costs() -> dict:
    """What an 8-member ensemble on the standard preset and the dx = 0.125 mm hemispherical 100 m/s
    run take here: a timed block of the real loop on each model times the steps such a run needs
    (from the stored study run where there is one, else the run's expected duration)."""
    from engine.ensemble import member_scenes
    from engine.physics.nose import nose_length
    from engine.presets import preset
    from engine.solver.stop_rule import expected_duration
    from pdimpact import accuracy as A

    stored = A.load()
    out = {}
    base = preset("standard", nose="hemispherical", impact_velocity=100.0)
    fine = preset("fine", nose="hemispherical", impact_velocity=100.0)
    cases = {"ensemble8_standard": (member_scenes(base, 8)[0], 8, base),
             "dx_0125mm_hemispherical_100": (A.Run("m-ladder", "hemispherical", 100.0, A._fixed_delta(8)).scene(), 1,
                                             fine)}
    for name, (scene, runs, like) in cases.items():
        timer = StepTimer(scene, 20)
        per_step = min(timer.once() for _ in range(2)) / 20
        rec = stored.get(A.physics_hash(scene))
        near = stored.get(A.physics_hash(like))  # the same impact on a stored grid: how long it lasts
        p = scene.projectile
        if rec:
            steps, source = rec["n_steps"], "stored run"
        elif near:
            steps, source = int(near["simulated_time"] / timer.model.dt), f"simulated time of the stored {like.preset} run"
        else:
            steps, source = int(expected_duration(p.impact_velocity, nose_length(p.nose, 0.5 * p.diameter,
                                                                                 p.cone_angle_deg),
                                                  scene.plate.thickness, scene.cap_time) / timer.model.dt), \
                "expected duration"
        out[name] = {"runs": runs, "n_points": len(timer.model.points.material), "n_bonds": timer.model.n_bonds,
                     "ms_per_step": 1e3 * per_step, "steps_per_run": steps, "steps_from": source,
                     "projected_s": runs * per_step * steps,
                     "measured_s": rec["wall_time_s"] * runs if rec else None}
    return out


def main(args) -> int:
    if getattr(args, "stability", False):
        from pdimpact.stability import main as stability_main

        for path in stability_main(args):
            print(f"wrote {path}")
        return 0
    if args.accuracy or args.report_only:
        for path in run_accuracy(args):
            print(f"wrote {path}")
        return 0
    if getattr(args, "throughput", False):
        from pdimpact.throughput import run_throughput

        res = run_throughput(args)
        if args.json:
            print(json.dumps(res))
        return 0
    if args.costs:
        res = run_costs()
        print(json.dumps(res) if args.json else "\n".join(f"{k:28s} {v}" for k, v in res.items()))
        return 0
    res = run_speed(args)
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:22s} {v}")
    return 0
