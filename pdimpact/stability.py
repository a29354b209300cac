"""Numerical hard cases: the scenes a user pushes the engine into, run on `coarse` and on a finer
grid, with their time-step sensitivity; `pdimpact bench --stability` writes docs/stability.md.

Every run is one JSON line in docs/stability/runs.jsonl, keyed by the case, the grid and the hash of
the scene's physics (pdimpact.accuracy.physics_hash) plus the engine version, so a re-run only adds
the rows the store lacks. All cases run on a 20 mm span (SPAN: the presets' 40 mm plate costs 3.5 x
the points), as the CI suite of the same cases, tests/verification/test_hard_cases.py, does.
"""
from __future__ import annotations

import dataclasses
import json
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeGuard

from engine import __version__

STORE = Path("docs/stability/runs.jsonl")
REPORT = "stability.md"
SPAN = 0.02  # m
# no snapshots (the report reads none); 100 history rows (a row costs a ledger pass between chunks)
NUMERICS = {"snapshots": 0, "history_points": 100}
# either side of the ballistic limit of coarse hemispherical on the 20 mm span, bisected by hand
# (tests/verification/test_hard_cases.py says how)
LIMIT_BELOW, LIMIT_ABOVE = 40.0, 42.0


@dataclass(frozen=True)
class Case:
    """One hard case: overrides on a preset, by section. dt_bound: an explicit numerics.dt as this
    fraction of the stable bound (engine.model.stable_dt_bound); force_dt: the same, but set on the
    built model past check_time_step (what a guard must catch)."""
    name: str
    title: str
    nose: str = "hemispherical"
    velocity: float = 180.0
    plate: dict = field(default_factory=dict)
    projectile: dict = field(default_factory=dict)
    numerics: dict = field(default_factory=dict)
    dt_bound: float | None = None
    force_dt: float | None = None
    finer: bool = True  # also run on the finer grid

    def scene(self, grid: str = "coarse", dt_safety: float | None = None):
        from engine import preset
        from engine.model import stable_dt_bound

        num = dict(self.numerics)
        if dt_safety is not None:
            num["dt_safety"] = dt_safety
        if grid != "coarse" and "dx" in num:  # a layer count of its own: the finer grid halves dx
            num["dx"] = 0.5 * num["dx"]
            if "horizon" in num:
                num["horizon"] = 0.5 * num["horizon"]
        proj = {**self.projectile, "nose": self.nose, "impact_velocity": self.velocity}
        plate = {"span_diameter": SPAN, **self.plate}
        num = {**NUMERICS, **num}
        scene = preset(grid, projectile=proj, plate=plate, numerics=num)
        if self.dt_bound is not None:
            dt = self.dt_bound * stable_dt_bound(scene)
            scene = preset(grid, projectile=proj, plate=plate, numerics={**num, "dt": dt})
        return scene


CASES = (
    Case("hemi600", "hemispherical, 600 m/s", velocity=600.0),
    Case("con600", "conical (90 degrees), 600 m/s", nose="conical", velocity=600.0),
    Case("blunt600", "blunt, 600 m/s", nose="blunt", velocity=600.0),
    Case("cone20", "conical, 20 degree apex, 150 m/s", nose="conical", velocity=150.0,
         projectile={"cone_angle_deg": 20.0}),
    Case("layers1", "1 layer through the thickness (dx = 1 mm, horizon 3.015 dx), hemispherical 180 m/s",
         numerics={"dx": 1e-3, "horizon": 3.015e-3}),
    Case("layers2", "2 layers through the thickness (the coarse lattice), hemispherical 180 m/s"),
    Case("mass3g", "3 g projectile, hemispherical 100 m/s", velocity=100.0, projectile={"mass": 0.003}),
    Case("plate3mm_100", "3 mm plate, hemispherical 100 m/s", velocity=100.0, plate={"thickness": 3e-3}),
    Case("plate3mm_180", "3 mm plate, hemispherical 180 m/s", plate={"thickness": 3e-3}),
    Case("limit_below", f"hemispherical {LIMIT_BELOW:g} m/s, just below the coarse ballistic limit",
         velocity=LIMIT_BELOW),
    Case("limit_above", f"hemispherical {LIMIT_ABOVE:g} m/s, just above the coarse ballistic limit",
         velocity=LIMIT_ABOVE),
    Case("dt095", "explicit dt = 0.95 x the stable bound, hemispherical 180 m/s", dt_bound=0.95, finer=False),
    Case("dt105", "explicit dt = 1.05 x the stable bound (refused: SceneError)", dt_bound=1.05, finer=False),
    Case("dt_forced", "dt = 2 x the stable bound forced past the check (a guard must stop it)", force_dt=2.0,
         finer=False),
    Case("dt_forced15", "dt = 1.5 x the stable bound forced past the check (the bound is sufficient, not sharp)",
         force_dt=1.5, finer=False),
    Case("float64", "precision float64 (default mixed), hemispherical 180 m/s", numerics={"precision": "float64"},
         finer=False),
)
GRIDS = ("coarse", "standard")
DT_SENSITIVITY = 0.5  # dt_safety of the time-step sensitivity run (the default is 0.8)


def rows(cases=CASES, grids=GRIDS) -> list:
    """(case, grid, dt_safety or None) in the order worth running: every coarse row first, then
    its time-step sensitivity, then the finer grid (minutes a run)."""
    out: list[tuple[Case, str, float | None]] = [(c, "coarse", None) for c in cases]
    out += [(c, "coarse", DT_SENSITIVITY) for c in cases if c.dt_bound is None and c.force_dt is None]
    out += [(c, g, None) for g in grids if g != "coarse" for c in cases if c.finer]
    return out


def row_key(case: Case, grid: str, dt_safety: float | None) -> str:
    from pdimpact.accuracy import physics_hash

    try:
        h = physics_hash(case.scene(grid, dt_safety))
    except Exception as e:  # noqa: BLE001 - a scene refused before it runs is a row of its own
        h = f"refused-{type(e).__name__}"
    forced = f"|forced{case.force_dt:g}" if case.force_dt else ""
    return f"{case.name}|{grid}|{dt_safety}|{h}{forced}"


def load(store: Path = STORE) -> dict:
    """row key -> the last record stored for it."""
    out = {}
    if store.exists():
        for line in store.read_text().splitlines():
            if line.strip():
                rec = json.loads(line)
                out[rec["key"]] = rec
    return out


def run_row(case: Case, grid: str, dt_safety: float | None) -> dict:
    """Run one row; a refused scene or a guard's stop is a record too (with 'error')."""
    from engine import run_model, simulate
    from engine.model import build_model, stable_dt_bound

    rec = {"case": case.name, "grid": grid, "dt_safety": dt_safety, "engine_version": __version__,
           "date": time.strftime("%Y-%m-%d"), "machine": f"{platform.node()} {platform.machine()}"}
    t0 = time.perf_counter()
    try:
        scene = case.scene(grid, dt_safety)
        rec["dt_bound"] = stable_dt_bound(scene)
        if case.force_dt:  # the stable bound's guard passed by: a model with the step replaced
            model = build_model(scene)
            result = run_model(dataclasses.replace(model, dt=case.force_dt * model.dt_stable))
        else:
            result = simulate(scene)
    except Exception as e:  # noqa: BLE001 - a refusal or a guard's stop is the finding
        rec["error"] = f"{type(e).__name__}: {e}"
        rec["wall_time_s"] = time.perf_counter() - t0
        return rec
    s = result.summary()
    for k in ("impact_velocity", "residual_velocity", "residual_velocity_uncertainty", "velocity_drop", "outcome",
              "decided", "decided_time", "first_contact_time", "dt", "n_points", "n_steps", "simulated_time",
              "wall_time_s", "energy_balance_error_max", "dx"):
        rec[k] = s[k]
    rec["layers"] = result.scene.layers
    rec["symmetry"] = result.symmetry
    rec["scene_hash"] = s["scene_hash"]
    return rec


def run_missing(selected: list, store: Path = STORE, log=sys.stderr) -> dict:
    """Run the rows the store lacks (same key and engine version), appending each as it ends."""
    store.parent.mkdir(parents=True, exist_ok=True)
    have = load(store)
    for k, (case, grid, dts) in enumerate(selected):
        key = row_key(case, grid, dts)
        rec = have.get(key)
        if rec is not None and rec["engine_version"] == __version__:
            continue
        rec = {"key": key, **run_row(case, grid, dts)}
        with store.open("a") as f:
            f.write(json.dumps(rec) + "\n")
        have[key] = rec
        what = rec.get("error") or f"{rec['outcome']} v_r {rec['residual_velocity']:.2f} m/s"
        log.write(f"[{k + 1}/{len(selected)}] {case.name} {grid} dt_safety={dts}: {what} "
                  f"({rec['wall_time_s']:.0f} s)\n")
        log.flush()
    return have


def _f(x, fmt="{:.2f}") -> str:
    return "-" if x is None else fmt.format(x)


def _std_u(rec: dict) -> tuple[float | None, str]:
    """The standard preset's stated uncertainty for this row's answer: the run's own, else that of
    the paper's plate at the standard discretisation for the same drop (extrapolated)."""
    u = rec.get("residual_velocity_uncertainty")
    if u is not None:
        return u, "the standard run's"
    if not rec.get("decided"):
        return None, ""
    from engine import preset
    from engine.uncertainty import calibration

    cal = calibration(preset("standard"))
    return (cal.of(rec["velocity_drop"]), "extrapolated") if cal else (None, "")


def _ran(r: dict | None) -> TypeGuard[dict]:
    """A stored row that ran (not missing, not refused or stopped by a guard)."""
    return r is not None and "error" not in r


def _verdicts(case: Case, have: dict) -> dict:
    base = have.get(row_key(case, "coarse", None))
    half = have.get(row_key(case, "coarse", DT_SENSITIVITY))
    fine = have.get(row_key(case, "standard", None)) if case.finer else None
    out = {"base": base, "half": half, "fine": fine, "dt": "pending", "dx": "pending" if case.finer else "n/a"}
    if _ran(base) and _ran(half):
        out["dt"] = f"{half['velocity_drop'] - base['velocity_drop']:+.2f}"
    elif case.dt_bound is not None or case.force_dt is not None:
        out["dt"] = "n/a"
    if _ran(base) and _ran(fine):
        d = fine["residual_velocity"] - base["residual_velocity"]
        u, how = _std_u(fine)
        if base["outcome"] != fine["outcome"]:
            out["dx"] = f"no: {base['outcome']} on coarse, {fine['outcome']} on standard"
        elif u is None:
            out["dx"] = f"{d:+.2f} m/s (no stated uncertainty)"
        elif u == 0.0:
            out["dx"] = "yes (both v_r = 0)" if d == 0.0 else f"no: {d:+.2f} m/s"
        else:
            out["dx"] = f"{'yes' if abs(d) <= 2 * u else 'no'}: {d:+.2f} m/s against 2u = {2 * u:.2f} ({how})"
    return out


def _row(label: str, rec: dict | None) -> str:
    if rec is None:
        return f"| {label} | not yet run | | | | | |"
    if "error" in rec:
        return f"| {label} | {rec['error'].split(':')[0]} | | stopped | | | {rec['wall_time_s']:.1f} |"
    return (f"| {label} | {rec['residual_velocity']:.2f} | {rec['velocity_drop']:.2f} | {rec['outcome']} | "
            f"{'yes' if rec['decided'] else 'NO'} | {rec['energy_balance_error_max']:.2e} | {rec['wall_time_s']:.1f} |")


def write_report(out_dir: str | Path = "docs", store: Path = STORE, cases=CASES) -> Path:
    have = load(store)
    lines = [
        "# Numerical hard cases",
        "",
        "Made by `pdimpact bench --stability` from the runs stored in `docs/stability/runs.jsonl` (a re-run only",
        "adds the rows the store lacks; `--report-only` rebuilds this page). The cases a user pushes the engine",
        "into, on the `coarse` preset with a 20 mm span (dx = 0.5 mm, 2 layers, quarter model), with the time-step",
        f"sensitivity (dt_safety 0.8, the default, against {DT_SENSITIVITY}) and the `standard` preset as the finer",
        "grid (dx = 0.25 mm, 4 layers, half model; a case with its own dx runs at half of it). The CI suite",
        "of the same cases is `tests/verification/test_hard_cases.py`.",
        "",
        "Columns: v_r and the velocity drop in m/s; energy error: `energy_balance_error_max` (the scene's guard",
        "`numerics.max_energy_error` stops a run above 0.01); wall: seconds of the time loop on a shared",
        "2-core machine (load varies: compare within a row only). dt: change of the velocity drop from",
        f"dt_safety 0.8 to {DT_SENSITIVITY}. dx: v_r(standard) - v_r(coarse), converged when within twice the",
        "standard preset's stated uncertainty (`residual_velocity_uncertainty` of the standard run; where that",
        "has none, the paper plate's standard calibration for the same drop, marked extrapolated). Coarse and",
        "standard differ in the horizon too (coarse: 2 delta), so 'no' says the coarse answer is a quick look,",
        "as README's accuracy table states with coarse's u. A wall time includes compiling the kernels",
        "where the run was the first of its variant in the process (the float64 row).",
        "",
        f"The ballistic limit of coarse hemispherical on this plate lies in ({LIMIT_BELOW:g}, {LIMIT_ABOVE:g}] m/s,",
        "bisected by hand: 40 rebounded; 60, 50, 45 and 42 perforated (v_r 43.3, 26.5, 20.5, 11.9 m/s);",
        "Lambert-Jonas through the 42 m/s run puts it at 40.3 m/s.",
        "",
        "| case | coarse v_r | outcome | energy error | wall s | dt | standard v_r | converged in dx |",
        "|---|---|---|---|---|---|---|---|",
    ]
    pending = []
    per_case = []
    for c in cases:
        v = _verdicts(c, have)
        b, f = v["base"], v["fine"]
        if b is None:
            bcol = "not yet run | | |"
        elif "error" in b:
            bcol = f"{b['error'].split(':')[0]} | refused/stopped | - | {b['wall_time_s']:.1f}"
        else:
            bcol = (f"{b['residual_velocity']:.2f} | {b['outcome']}{'' if b['decided'] else ' (UNDECIDED)'} | "
                    f"{b['energy_balance_error_max']:.1e} | {b['wall_time_s']:.1f}")
        fcol = ("n/a" if not c.finer else "not yet run" if f is None else
                f.get("error", "").split(":")[0] or f"{f['residual_velocity']:.2f}")
        lines.append(f"| {c.name}: {c.title} | {bcol} | {v['dt']} | {fcol} | {v['dx']} |")
        labels = [("coarse", b), (f"coarse, dt_safety {DT_SENSITIVITY}", v["half"])]
        if c.dt_bound is not None or c.force_dt is not None:
            labels = labels[:1]
        if c.finer:
            labels.append(("standard, dx and horizon halved" if "dx" in c.numerics else "standard", f))
        pending += [f"{c.name} ({lab})" for lab, r in labels if r is None]
        per_case += ["", f"### {c.name}: {c.title}", "",
                     "| grid | v_r | drop | outcome | decided | energy error max | wall s |", "|---|---|---|---|---|---|---|"]
        per_case += [_row(lab, r) for lab, r in labels]
        errs = [f"{lab}: `{r['error']}`" for lab, r in labels if r is not None and "error" in r]
        if errs:
            per_case += [""] + [f"- {e}" for e in errs]
    lines += ["", "Pending rows (not yet run): " + (", ".join(pending) if pending else "none") + ".", ""]
    near = _verdicts(next(c for c in cases if c.name == "limit_above"), have)
    if near["base"] and near["fine"] and "error" not in near["fine"] and "error" not in near["base"]:
        d = near["fine"]["residual_velocity"] - near["base"]["residual_velocity"]
        if abs(d) > 2 * (near["base"].get("residual_velocity_uncertainty") or 0.0):
            lines += [f"Near the ballistic limit the grids disagree far beyond the stated uncertainties: at "
                      f"{LIMIT_ABOVE:g} m/s standard gives {d:+.1f} m/s on coarse's v_r, while coarse states "
                      f"u = {near['base']['residual_velocity_uncertainty']:.2f} m/s (calibrated at 100 and 180 m/s, "
                      "where the drop is small against v_r). Coarse runs twice the horizon, so twice the bond "
                      "fracture energy at the same s_u: its limit lies higher. A coarse answer near the limit is "
                      "no estimate of the standard one, and its stated uncertainty does not cover that.", ""]
    lines += ["## Per case"] + per_case + [""]
    path = Path(out_dir) / REPORT
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return path


def main(args) -> list:
    """`pdimpact bench --stability`: run the missing rows (coarse first; --stability-grid coarse skips the
    finer grid), then write docs/stability.md."""
    if args.threads:  # simulate keeps Numba's thread count when the scene names none
        import numba

        numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    if not args.report_only:
        grids = tuple(args.stability_grid or GRIDS)
        run_missing([r for r in rows(grids=grids) if r[1] in grids])
    return [write_report(args.out)]
