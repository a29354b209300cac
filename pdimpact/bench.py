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
from pathlib import Path

import numpy as np

LAMMPS_DECK = Path(__file__).resolve().parent.parent / "bench" / "lammps_plate_pmb.in"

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
        from engine.simulation import _State, advance, max_speed

        st = _State(self.model)
        advance(self.model, st, 5, max_speed(st))
        t0 = time.perf_counter()
        advance(self.model, st, self.steps, max_speed(st))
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
    """LAMMPS peri/pmb on the same plate, horizon and step count (bench/lammps_plate_pmb.in)."""
    lmp = lammps_command()
    if lmp is None or not LAMMPS_DECK.exists():
        return None
    cmd = lmp + ["-in", str(LAMMPS_DECK), "-log", "none", "-var", "steps", str(steps), "-var", "dx", repr(dx)]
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
    scene = preset(args.preset, nose="hemispherical", impact_velocity=100.0,
                   numerics={"symmetry": args.symmetry, **({"precision": args.precision} if args.precision else {}),
                             **({"threads": threads} if threads else {})})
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


# --- speed against error -------------------------------------------------------------------------

LADDER = (1.0e-3, 0.5e-3, 1.0e-3 / 3, 0.25e-3, 0.2e-3)


def richardson(h: np.ndarray, v: np.ndarray) -> dict:
    """Extrapolate v(h) = v* + C h^p from the three finest runs (unequal ratios allowed: p from a
    1-D root find). Returns v*, p, or a reason why the sequence does not allow it."""
    h3, v3 = h[-3:], v[-3:]
    d1, d2 = v3[1] - v3[0], v3[2] - v3[1]
    if d1 == 0 or d2 == 0 or np.sign(d1) != np.sign(d2):
        return {"ok": False, "reason": "differences of the three finest runs change sign (not monotone): "
                                       "not in the asymptotic range, no extrapolation"}

    def g(p):  # (v1 - v0)/(v2 - v1) = (h0^p - h1^p)/(h1^p - h2^p)
        return (h3[0] ** p - h3[1] ** p) / (h3[1] ** p - h3[2] ** p) - d1 / d2

    lo, hi = 0.2, 8.0
    if g(lo) * g(hi) > 0:
        return {"ok": False, "reason": f"no order p in [{lo}, {hi}] fits the three finest runs"}
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if g(lo) * g(mid) > 0 else (lo, mid)
    p = 0.5 * (lo + hi)
    C = d2 / (h3[2] ** p - h3[1] ** p)
    return {"ok": True, "order": p, "v_star": v3[2] - C * h3[2] ** p}


def run_accuracy(args) -> dict:
    from engine import preset, simulate

    rows = []
    for dx in LADDER:
        scene = preset(args.preset, nose="hemispherical", impact_velocity=100.0, numerics={"dx": dx})
        r = simulate(scene)
        rows.append({"dx": scene.effective_dx, "residual_velocity": r.residual_velocity, "outcome": r.outcome,
                     "wall_time_s": r.wall_time_s + r.setup_time_s, "n_points": r.n_points, "n_bonds": r.n_bonds,
                     "n_steps": r.n_steps, "symmetry": r.symmetry, "energy_balance_error": r.energy_balance_error})
        sys.stderr.write(f"dx = {dx * 1e3:.3f} mm: {r.residual_velocity:.3f} m/s in {rows[-1]['wall_time_s']:.1f} s\n")
    h = np.array([r["dx"] for r in rows])
    v = np.array([r["residual_velocity"] for r in rows])
    ext = richardson(h, v)
    ref = ext["v_star"] if ext["ok"] else v[-1]
    for r in rows:
        r["error"] = abs(r["residual_velocity"] - ref) / ref
    return {"scene": "hemispherical, 100 m/s, preset " + args.preset, "rows": rows, "richardson": ext,
            "reference_velocity": ref,
            "reference": "Richardson extrapolation" if ext["ok"] else "finest run (no extrapolation)"}


def write_accuracy(result: dict, folder: str) -> tuple[Path, Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    ext = result["richardson"]
    lines = [
        "# Speed against error: residual velocity over a grid-spacing ladder", "",
        f"Scene: {result['scene']}; reference {result['reference']} = {result['reference_velocity']:.3f} m/s"
        + (f" (observed order p = {ext['order']:.2f})." if ext["ok"] else f". {ext['reason']}."), "",
        "Made by `pdimpact bench --accuracy` on the project's 2-core machine.", "",
        "| dx (mm) | points | bonds | steps | symmetry | residual (m/s) | error vs reference | wall (s) | energy error |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        lines.append(f"| {r['dx'] * 1e3:.3f} | {r['n_points']:,} | {r['n_bonds']:,} | {r['n_steps']:,} | {r['symmetry']} | "
                     f"{r['residual_velocity']:.3f} | {100 * r['error']:.2f} % | {r['wall_time_s']:.1f} | "
                     f"{r['energy_balance_error']:.1e} |")
    md = out / "accuracy.md"
    md.write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(6, 4.5), dpi=100)
    rows = [r for r in result["rows"] if r["error"] > 0]
    ax.loglog([r["wall_time_s"] for r in rows], [100 * r["error"] for r in rows], "o-")
    for r in rows:
        ax.annotate(f"dx={r['dx'] * 1e3:.2f} mm", (r["wall_time_s"], 100 * r["error"]), fontsize=8,
                    textcoords="offset points", xytext=(4, 4))
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel("residual-velocity error (%)")
    ax.set_title(f"{result['scene']}\nreference: {result['reference']}", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    png = out / "accuracy.png"
    fig.savefig(png)
    plt.close(fig)
    return md, png


def main(args) -> int:
    if args.accuracy:
        res = run_accuracy(args)
        md, png = write_accuracy(res, args.out)
        if args.json:
            print(json.dumps(res))
        else:
            print(md.read_text())
            print(f"wrote {md} and {png}")
        return 0
    res = run_speed(args)
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:22s} {v}")
    return 0
