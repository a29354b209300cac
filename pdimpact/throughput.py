"""`pdimpact bench --throughput`: where users spend their time, A/B against another tree.

Items (each in a fresh process, so that its thread pool, its cache and its load are its own):
- step: ms/step and G directed bond updates/s of `steps` steps of the real loop from the start of
  a hemispherical 100 m/s impact (bench.StepTimer, best of 3 blocks), at 1 and 2 threads;
- run: the whole run of one case (`simulate`, the engine's own thread choice), the first in its
  process (wall_s: with loading the compiled kernels from Numba's cache) and the same run again
  (warm_s: what each further run of a sweep, an ensemble pool or a warm service worker takes);
- ensemble: an 8-member ensemble (the CLI's `--ensemble 8`);
- v50: a V50-like study, 6 speeds x 4 members around the limit.
Each item runs "as loaded" (whatever else the machine is doing) and with two CPU-bound processes
beside it. With --baseline DIR every item also runs with DIR (another checkout, e.g. the tree
before a change) on the import path, alternating with this tree, and the report gives the ratio
new / baseline per item: both sides of a ratio in the same minute. A tree without
engine.ensemble_pool runs its groups one after the other, as its CLI does. The figures depend on
the machine and its load: the report names the load average beside each.

This file is also the item runner: `python throughput.py '<json item>'` prints one JSON line.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

PAPER_CASES = tuple((nose, v) for v in (100.0, 180.0) for nose in ("hemispherical", "conical", "blunt"))
V50_SPEEDS = (30.0, 35.0, 40.0, 45.0, 50.0, 60.0)  # coarse hemispherical: the limit lies inside


# --- the item runner (the imports below work on any tree of the engine) --------------------------

def _step(spec: dict) -> dict:
    import numba

    from engine import preset
    from engine.model import build_model
    from engine.solver.stepper import Stepper

    numba.set_num_threads(min(spec["threads"], numba.config.NUMBA_NUM_THREADS))
    scene = preset(spec["preset"], nose="hemispherical", impact_velocity=100.0)
    model = build_model(scene)
    walls = []
    for _ in range(3):
        run = Stepper(model)
        run.advance(5)
        t0 = time.perf_counter()
        run.advance(spec["steps"])
        walls.append(time.perf_counter() - t0)
    wall = min(walls)
    return {"ms_per_step": 1e3 * wall / spec["steps"], "g_bond_updates_per_s": model.n_bonds * spec["steps"] / wall / 1e9,
            "n_bonds": model.n_bonds, "symmetry": model.symmetry, "threads": numba.get_num_threads()}


def _scenes(spec: dict) -> list:
    from engine import preset

    if spec["item"] == "run":
        return [preset(spec["preset"], nose=spec["nose"], impact_velocity=spec["velocity"])]
    from engine.ensemble import member_scenes

    speeds = [spec["velocity"]] if spec["item"] == "ensemble" else list(V50_SPEEDS)
    return [s for v in speeds for s in member_scenes(preset(spec["preset"], nose="hemispherical", impact_velocity=v),
                                                      spec["members"])]


def _group(spec: dict) -> dict:
    import importlib.util

    from engine import simulate

    scenes = _scenes(spec)
    t0 = time.perf_counter()
    if len(scenes) > 1 and importlib.util.find_spec("engine.ensemble_pool") is not None:
        from engine.ensemble_pool import run_many

        results, how = run_many(scenes), "side by side"
    else:
        results, how = [simulate(s) for s in scenes], "one after the other"
    wall = time.perf_counter() - t0
    out = {"wall_s": wall, "runs": len(scenes), "how": how, "steps": sum(r.n_steps for r in results),
           "residual_velocity": [r.residual_velocity for r in results]}
    if spec["item"] == "run":  # the same run again in this process: no kernel to load from the cache
        t0 = time.perf_counter()
        simulate(scenes[0])
        out["warm_s"] = time.perf_counter() - t0
    return out


def item_main(arg: str) -> None:
    spec = json.loads(arg)
    out = _step(spec) if spec["item"] == "step" else _group(spec)
    print(json.dumps(out))


# --- the driver ------------------------------------------------------------------------------

def _load() -> float:
    with open("/proc/loadavg") as f:
        return float(f.read().split()[0])


def _run_item(spec: dict, tree: str) -> dict:
    env = dict(os.environ, PYTHONPATH=tree)
    env.pop("NUMBA_NUM_THREADS", None)
    load = _load()
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, __file__, json.dumps(spec)], env=env, capture_output=True, text=True,
                         timeout=3600, cwd=tree)
    if out.returncode != 0:
        return {"error": out.stderr[-600:], "load_before": load}
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res.update(load_before=load, load_after=_load(), process_s=time.perf_counter() - t0)
    return res


class Burners:
    """Two CPU-bound processes beside the measurement (python busy loops), started and ended here."""

    def __init__(self, n: int):
        self.n = n
        self.procs: list[subprocess.Popen] = []

    def __enter__(self):
        self.procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(self.n)]
        time.sleep(1.0)
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            p.wait(10)


def items(args) -> list:
    presets = ["tiny", "coarse"] + (["standard"] if args.standard else [])
    out: list[dict] = [{"item": "step", "preset": p, "threads": t,
                        "steps": 400 if p == "tiny" else 200 if p == "coarse" else 50}
           for p in presets for t in (1, 2)]
    out += [{"item": "run", "preset": "coarse", "nose": n, "velocity": v} for n, v in PAPER_CASES]
    out += [{"item": "run", "preset": "tiny", "nose": "hemispherical", "velocity": 180.0}]
    out += [{"item": "ensemble", "preset": "coarse", "velocity": 100.0, "members": 8}]
    if not args.no_v50:
        out += [{"item": "v50", "preset": "coarse", "members": 4}]
    if args.standard:
        out += [{"item": "run", "preset": "standard", "nose": "hemispherical", "velocity": 100.0},
                {"item": "ensemble", "preset": "standard", "velocity": 100.0, "members": 8}]
    only = getattr(args, "only", None)
    if only:  # e.g. "step", "run:coarse:hemispherical:180"
        out = [s for s in out if any(_matches(s, o) for o in only)]
    return out


def _matches(spec: dict, pattern: str) -> bool:
    """An item matches "kind[:preset[:nose[:velocity]]]"."""
    want = pattern.split(":")
    have = [spec["item"], spec.get("preset", ""), spec.get("nose", ""), f"{spec.get('velocity', '')}"]
    return all(w == h or (i == 3 and h and float(w) == float(h)) for i, (w, h) in enumerate(zip(want, have)))


def run_throughput(args) -> dict:
    here = str(Path(__file__).resolve().parents[1])
    trees = [("new", here)] + ([("baseline", str(Path(args.baseline).resolve()))] if args.baseline else [])
    conditions = ([] if getattr(args, "burners_only", False) else ["as loaded"]) + \
        ([] if args.no_burners else ["2 CPU-bound beside"])
    report = []
    for cond in conditions:
        for spec in items(args):
            row: dict = {"condition": cond, **spec}
            for rep in range(args.repeats):
                for name, tree in (trees if rep % 2 == 0 else trees[::-1]):  # A B, then B A
                    if cond == "as loaded":
                        res = _run_item(spec, tree)
                    else:
                        with Burners(2):
                            res = _run_item(spec, tree)
                    row.setdefault(name, []).append(res)
            key = "ms_per_step" if spec["item"] == "step" else "wall_s"
            best = {n: min((r[key] for r in row[n] if key in r), default=None) for n, _ in trees}
            row["best"] = best
            new, base = best.get("new"), best.get("baseline")
            if args.baseline and new and base:
                row["ratio_new_over_baseline"] = new / base
            report.append(row)
            if not args.json:
                print(_line(row, key), flush=True)
    return {"rows": report}


def _line(row: dict, key: str) -> str:
    what = {k: row[k] for k in ("item", "preset", "threads", "nose", "velocity", "members") if k in row}
    parts = [row["condition"], " ".join(f"{v}" for v in what.values())]
    for name in ("new", "baseline"):
        if name in row:
            rs = row[name]
            vals = ", ".join(f"{r[key]:.4g}" if key in r else "error" for r in rs)
            loads = ", ".join(f"{r.get('load_before', 0):.1f}" for r in rs)
            parts.append(f"{name} {key} [{vals}] (load {loads})")
            if any("warm_s" in r for r in rs):
                warm = ", ".join(f"{r['warm_s']:.4g}" if "warm_s" in r else "-" for r in rs)
                parts.append(f"{name} warm_s [{warm}]")
    if "ratio_new_over_baseline" in row:
        parts.append(f"ratio {row['ratio_new_over_baseline']:.3f}")
    return " | ".join(parts)


if __name__ == "__main__":
    item_main(sys.argv[1])
