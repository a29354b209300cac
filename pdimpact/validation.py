"""`pdimpact validate`: the validation report, docs/validation.md and its figures under
docs/validation/, against the findings of S.R. Kazemi and M. Shakouri, AUT J. Mech. Eng. 7(2) (2023)
175-184, who reproduce the gas-gun tests of K.M. Kpenyigba, T. Jankowiak, A. Rusinek and R. Pesci,
Thin-Walled Structures 65 (2013) 93-104.

What runs: the three noses at the paper's 100 and 180 m/s (velocity histories, damage maps), and a
ballistic sweep per nose (engine.sweep's analysis on the preset's own lattice, one run per speed)
with the bracket bisected and an ensemble of lattice registrations at the refined V50 estimate.
Every run is one JSON line of a store (docs/validation/runs.jsonl) keyed by the physics hash of its
scene (pdimpact.accuracy.physics_hash) and the engine version, so a second call reuses what is
stored and runs only what is missing; the report is then rebuilt from the store.
"""
from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from engine import __version__

NOSES = ("hemispherical", "conical", "blunt")
# runs handed to the pool at a time, per worker: the store is written after each chunk (what a stopped
# call keeps), and each chunk starts a pool of fresh processes (a few seconds on 2 cores)
CHUNK_PER_WORKER = 4
PAPER_SPEEDS = (100.0, 180.0)  # m/s: the paper's velocity histories (its figs. 9-10) and damage (figs. 7-8)
DEFAULT_SPEEDS = ("30:200:10",)  # m/s: the sweep's grid (the paper's tests span about 70-180 m/s)
K = 2.0  # coverage factor of a resolved difference: |x1 - x2| > K sqrt(u1^2 + u2^2) (GUM, JCGM 100:2008, 6.3: k = 2, ~95 %)
SLOWDOWN_FRACTION = 0.9  # the slowdown time is when the projectile has lost this share of its drop
REFINE_TOLERANCE = 2.0  # m/s: the bracket is bisected until V50's interval is at most this wide
REFINE_BUDGET = 12  # runs the bisection may add, every nose together (3 per nose halve 10 m/s to 1.25)
NEAR_LIMIT_MEMBERS = 4  # lattice registrations run at each nose's refined V50 estimate (0: none)
# Where the registrations run: at that estimate, then, while they all agree, NEAR_LIMIT_STEP below it (all
# perforated) or above (none did), up to NEAR_LIMIT_POINTS speeds. The single runs' symmetric lattice is
# biased either way (coarse: hemispherical shifted lattices perforate below its limit, conical ones above);
# the step is half the default grid's 10 m/s, about the registration scatter of the coarse limit (2 of 4
# shifted registrations perforated at 35 m/s where the symmetric one rebounds to 38.75, docs/ballistics.md)
NEAR_LIMIT_STEP = 5.0  # m/s
NEAR_LIMIT_POINTS = 2
ROOT = Path(__file__).resolve().parents[1]
ACCURACY_STORE = ROOT / "docs" / "accuracy" / "runs.jsonl"  # the accuracy studies' runs (pdimpact.accuracy)
HOLDS, FAILS, OPEN = "holds", "does not hold", "not resolved at this uncertainty"
LABEL = {"hemispherical": "hemi", "conical": "cone", "blunt": "blunt"}


class ValidationError(ValueError):
    """Bad input to the report: `flag` names the option."""

    def __init__(self, flag: str, message: str):
        super().__init__(f"{flag}: {message}")
        self.flag = flag


@dataclass
class Options:
    preset: str = "coarse"
    out: Path = Path("docs")
    velocities: Sequence[str] = DEFAULT_SPEEDS
    workers: int | None = None
    refresh: bool = False
    refine_budget: int = REFINE_BUDGET
    tolerance: float = REFINE_TOLERANCE
    near_limit_members: int = NEAR_LIMIT_MEMBERS
    near_limit_points: int = NEAR_LIMIT_POINTS
    accuracy_store: Path = ACCURACY_STORE
    log: Any = field(default=sys.stderr)


# --- the run store --------------------------------------------------------------------------

def store_path(out: Path) -> Path:
    return Path(out) / "validation" / "runs.jsonl"


def load_store(path: Path) -> dict[str, dict]:
    """physics hash -> the last record stored for it with this engine's version."""
    out: dict[str, dict] = {}
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                rec = json.loads(line)
                if rec.get("engine_version") == __version__:
                    out[rec["physics_hash"]] = rec
    return out


def _g(x: float) -> float:
    return float(f"{x:.7g}")


def damage_map(result) -> dict | None:
    """Top view of the final damage: per lattice column of the model that ran, the largest damage over
    the layers at the last snapshot, in the reference sheet (x, y in m; damage 1 - intact/initial bonds, -)."""
    import numpy as np

    if not result.snapshots:
        return None
    snap = result.snapshots[-1]
    dx = result.scene.effective_dx
    ij = np.round(snap.reference[:, :2] / (0.5 * dx)).astype(np.int64)  # half-spacing keys: any registration
    keys, inv = np.unique(ij, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    dmax = np.zeros(len(keys))
    np.maximum.at(dmax, inv, snap.damage)
    xy = np.zeros((len(keys), 2))
    np.add.at(xy, inv, snap.reference[:, :2])
    xy /= np.bincount(inv, minlength=len(keys))[:, None]
    return {"time": _g(snap.time), "dx": dx, "symmetry": result.symmetry,
            "x": [round(float(v), 7) for v in xy[:, 0]], "y": [round(float(v), 7) for v in xy[:, 1]],
            "damage": [round(float(v), 3) for v in dmax]}


def record_of(scene, result, keep_map: bool) -> dict:
    from engine.columns import LEDGER_TERMS
    from pdimpact.accuracy import physics_hash

    h = result.history
    return {"physics_hash": physics_hash(scene), "engine_version": result.engine_version,
            "nose": scene.projectile.nose, "impact_velocity": scene.projectile.impact_velocity,
            "preset": scene.preset, "registration": list(scene.numerics.registration),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": f"{platform.node()} {platform.machine()}",
            "summary": result.summary(), "symmetry": result.symmetry,
            "history": {"time": [_g(t) for t in h["time"]], "velocity": [_g(v) for v in h["velocity"]]},
            "ledger_end": {k: float(h[k][-1]) for k in LEDGER_TERMS},
            "damage_map": damage_map(result) if keep_map else None}


class Runner:
    """Runs the scenes the store lacks (side by side, engine.ensemble_pool.run_many) and appends each
    chunk's records as it ends; counts what it ran and what it reused."""

    def __init__(self, path: Path, workers: int | None, refresh: bool, log):
        self.path, self.workers, self.log = path, workers, log
        self.have = {} if refresh else load_store(path)
        self.new = 0
        self.reused = 0
        self._seen: set[str] = set()

    def run(self, items: list[tuple[Any, bool]]) -> list[dict]:
        """items: (scene, keep the damage map); returns their records in order."""
        from engine.ensemble_pool import default_workers, run_many
        from pdimpact.accuracy import physics_hash

        hashes = [physics_hash(sc) for sc, _ in items]
        todo = [(h, sc, keep) for h, (sc, keep) in zip(hashes, items)
                if h not in self.have or (keep and self.have[h].get("damage_map") is None)]
        for h in hashes:
            if h in self.have and h not in self._seen and all(h != t[0] for t in todo):
                self.reused += 1
            self._seen.add(h)
        todo = list({h: (h, sc, keep) for h, sc, keep in todo}.values())
        if todo:
            workers = self.workers or default_workers(len(todo))
            chunk = max(1, CHUNK_PER_WORKER * workers)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            for start in range(0, len(todo), chunk):
                part = todo[start:start + chunk]
                t0 = time.perf_counter()
                results = run_many([sc for _, sc, _ in part], self.workers)
                with self.path.open("a") as f:
                    for (h, sc, keep), r in zip(part, results):
                        rec = record_of(sc, r, keep)
                        f.write(json.dumps(rec, allow_nan=False) + "\n")
                        self.have[h] = rec
                self.new += len(part)
                del results
                names = ", ".join(f"{LABEL[sc.projectile.nose]} {sc.projectile.impact_velocity:g}" for _, sc, _ in part)
                self.log.write(f"validate: {self.new} run(s) done ({names} m/s: {time.perf_counter() - t0:.0f} s)\n")
                self.log.flush()
        return [current_u(self.have[h], sc) for h, (sc, _) in zip(hashes, items)]


@dataclass(frozen=True)
class _Stored:
    """What engine.uncertainty reads of an answer, from a stored summary and its scene."""
    scene: Any
    decided: bool
    perforated: bool
    velocity_drop: float


def current_u(rec: dict, scene) -> dict:
    """The record with its single run's u (and how it was found) from today's calibration
    (engine/calibration.json), not the one it ran with: a calibration widened since (docs/accuracy.md)
    moves every stored run's u with it. The stored file keeps what the run said."""
    from engine.uncertainty import uncertainty

    s = rec["summary"]
    u, how = uncertainty(_Stored(scene, s["decided"], s["perforated"], s["velocity_drop"]))
    if u == s.get("residual_velocity_uncertainty") and how == s.get("uncertainty_method"):
        return rec
    return {**rec, "summary": {**s, "residual_velocity_uncertainty": u, "uncertainty_method": how}}


# --- the verdicts (pure functions of numbers and their standard uncertainties) -----------------

def resolved(x1: float, u1: float | None, x2: float, u2: float | None) -> bool | None:
    """Whether x1 and x2 differ beyond K times their combined standard uncertainty (None: a u is missing)."""
    if u1 is None or u2 is None:
        return None
    return abs(x1 - x2) > K * math.sqrt(u1**2 + u2**2)  # combined u of a difference of independent values (GUM 5.1.2)


def combine(verdicts: Sequence[str]) -> str:
    """One verdict of several parts: holds if every part holds, does not hold if any part fails."""
    if any(v == FAILS for v in verdicts):
        return FAILS
    return HOLDS if verdicts and all(v == HOLDS for v in verdicts) else OPEN


def verdict_largest(target: str, values: dict[str, tuple[float, float | None]]) -> str:
    """`target`'s value is the largest: holds if it exceeds every other by a resolved difference; does
    not hold if some other exceeds it by one; otherwise (or a u missing) not resolved."""
    x, u = values[target]
    parts = []
    for name, (y, uy) in values.items():
        if name == target:
            continue
        r = resolved(x, u, y, uy)
        parts.append(OPEN if r is None or not r else HOLDS if x > y else FAILS)
    return combine(parts)


def verdict_equal(values: dict[str, tuple[float, float | None]], margin: float | None) -> str:
    """The values are nearly equal: does not hold if some pair differs by a resolved difference; holds
    if none does and the largest band K sqrt(u1^2 + u2^2) is narrower than `margin` (a difference the
    claim calls not equal: the contrast drawn at the other speed), else not resolved (the band could
    hide a difference that large); a u missing: not resolved."""
    items = list(values.values())
    bands = []
    for i in range(len(items)):
        for j in range(i + 1, len(items)):
            (x, u), (y, v) = items[i], items[j]
            r = resolved(x, u, y, v)
            if r is None:
                return OPEN
            if r:
                return FAILS
            bands.append(K * math.sqrt(u**2 + v**2))  # type: ignore[operator]
    if margin is None or not bands or max(bands) >= margin:
        return OPEN
    return HOLDS


def expected_mode(nose: str) -> str:
    return "plug" if nose == "blunt" else "petals"


def verdict_mode(nose: str, mode: str | None, perforated: bool, decided: bool) -> str:
    """Petals (and no plug) for a pointed nose, a plug for the blunt one; a run that did not perforate
    or was not decided says nothing of how the sheet is perforated."""
    if mode is None or not decided or not perforated:
        return OPEN
    if nose == "blunt":
        return HOLDS if "plug" in mode else FAILS
    return HOLDS if mode == "petals" else FAILS


def slowdown(t: Sequence[float], v: Sequence[float], v0: float, drop: float, u_drop: float | None,
             t_contact: float | None) -> dict[str, float | None]:
    """The slowdown of a history: tau (s), from first contact to when the projectile has lost
    SLOWDOWN_FRACTION of its drop (linear between history rows), and the mean deceleration over it,
    a = SLOWDOWN_FRACTION drop / tau (m/s^2). u(tau): the row interval as a rectangular distribution,
    half-width dt/2, u = dt / (2 sqrt 3) (GUM 4.3.7); u(a) = a sqrt((u_drop/drop)^2 + (u_tau/tau)^2)
    (first-order propagation, GUM 5.1.6); the lattice's error of the time scale itself is not calibrated."""
    out: dict[str, float | None] = {"tau": None, "tau_u": None, "decel": None, "decel_u": None}
    if t_contact is None or drop <= 0 or len(t) < 2:
        return out
    level = v0 - SLOWDOWN_FRACTION * drop
    for k in range(1, len(t)):
        if t[k] >= t_contact and v[k] <= level:
            f = (v[k - 1] - level) / (v[k - 1] - v[k]) if v[k - 1] != v[k] else 1.0
            tc = t[k - 1] + min(max(f, 0.0), 1.0) * (t[k] - t[k - 1])
            tau = max(tc - t_contact, 1e-12)
            u_tau = (t[k] - t[k - 1]) / (2 * math.sqrt(3))
            a = SLOWDOWN_FRACTION * drop / tau
            u_a = None if u_drop is None else a * math.sqrt((u_drop / drop) ** 2 + (u_tau / tau) ** 2)
            return {"tau": tau, "tau_u": u_tau, "decel": a, "decel_u": u_a}
    return out


def verdicts(cases: dict[tuple[str, float], dict]) -> list[dict]:
    """The four findings from the paper cases: cases[(nose, speed)] holds `drop`, `u` (m/s), `decel`,
    `decel_u` (m/s^2), `mode`, `perforated`, `decided`. Returns one dict per finding."""
    out = []
    parts, nums = [], []
    for v in PAPER_SPEEDS:
        vals = {n: (cases[(n, v)]["decel"], cases[(n, v)]["decel_u"]) for n in NOSES}
        if any(x is None for x, _ in vals.values()):
            parts.append(OPEN)
            nums.append(f"{v:g} m/s: no slowdown time")
            continue
        parts.append(verdict_largest("blunt", vals))
        nums.append(f"{v:g} m/s: " + ", ".join(f"{LABEL[n]} {x / 1e6:.3f} ± {_u(u, 1e6)}" for n, (x, u) in vals.items())
                    + f" m/s per µs → {parts[-1]}")
    out.append({"finding": "a", "claim": "the blunt nose slows the projectile fastest (largest mean deceleration "
                "until 90 % of the drop)", "verdict": combine(parts), "numbers": "; ".join(nums)})
    d100 = {n: (cases[(n, 100.0)]["drop"], cases[(n, 100.0)]["u"]) for n in NOSES}
    out.append({"finding": "b", "claim": "at 100 m/s the hemispherical nose's velocity drop is clearly the largest",
                "verdict": verdict_largest("hemispherical", d100), "numbers": _drops(d100)})
    d180 = {n: (cases[(n, 180.0)]["drop"], cases[(n, 180.0)]["u"]) for n in NOSES}
    x100 = [x for x, _ in d100.values()]
    margin = max(x100) - min(x100)
    bands = [K * math.hypot(u, w) for i, (_, u) in enumerate(d180.values()) for j, (_, w) in enumerate(d180.values())
             if i < j and u is not None and w is not None]
    out.append({"finding": "c", "claim": "at 180 m/s the three drops are nearly equal",
                "verdict": verdict_equal(d180, margin),
                "numbers": _drops(d180) + f"; largest difference {_spread(d180):.2f} m/s, "
                           f"band {max(bands) if bands else math.nan:.2f} m/s against the 100 m/s contrast {margin:.2f} m/s"})
    modes = []
    for v in PAPER_SPEEDS:
        for n in NOSES:
            c = cases[(n, v)]
            modes.append((f"{LABEL[n]} {v:g}: {c['mode']}", verdict_mode(n, c["mode"], c["perforated"], c["decided"])))
    out.append({"finding": "d", "claim": "petals form for the pointed noses, a plug for the blunt one",
                "verdict": combine([m[1] for m in modes]),
                "numbers": "; ".join(f"{t} ({'as claimed' if w == HOLDS else 'not as claimed' if w == FAILS else 'not read'})"
                                     for t, w in modes)})
    return out


def _u(u: float | None, scale: float = 1.0) -> str:
    return "?" if u is None else f"{u / scale:.3f}" if scale != 1.0 else f"{u:.2f}"


def _spread(vals: dict[str, tuple[float, float | None]]) -> float:
    xs = [x for x, _ in vals.values()]
    return max(xs) - min(xs)


def _drops(vals: dict[str, tuple[float, float | None]]) -> str:
    return "drops " + ", ".join(f"{LABEL[n]} {x:.2f} ± {_u(u)}" for n, (x, u) in vals.items()) + " m/s (± u)"


# --- the study --------------------------------------------------------------------------------

def _plan(opts: Options, speeds: list[float]):
    from engine.presets import PRESET_NAMES, preset
    from engine.sweep import Plan, SweepError

    if opts.preset not in PRESET_NAMES:
        raise ValidationError("--preset", f"'{opts.preset}' is unknown (allowed: {', '.join(PRESET_NAMES)})")
    if opts.workers is not None and opts.workers < 1:
        raise ValidationError("--workers", "at least 1")
    if not opts.tolerance > 0:
        raise ValidationError("--tolerance", f"{opts.tolerance} m/s: must be > 0")
    if opts.refine_budget < 0:
        raise ValidationError("--refine-budget", "at least 0")
    if not (opts.near_limit_members == 0 or 2 <= opts.near_limit_members <= 64):
        raise ValidationError("--near-limit-ensemble", f"{opts.near_limit_members} (allowed: 0, or 2 to 64)")
    plan = Plan(base=preset(opts.preset), noses=list(NOSES), speeds=speeds, members=1, workers=opts.workers,
                tolerance=opts.tolerance)
    try:
        plan.check()
    except SweepError as e:
        raise ValidationError(e.flag, str(e).split(": ", 1)[1]) from None
    return plan


def run_study(opts: Options) -> dict[str, Any]:
    """Run (or read from the store) every run of the report; returns what the report is built from."""
    from engine.sweep import BUDGET_SPENT, SweepError, next_speeds, nose_document, parse_velocities

    try:
        grid = parse_velocities(list(opts.velocities))
    except SweepError as e:
        raise ValidationError("--velocities", str(e).split(": ", 1)[1]) from None
    speeds = sorted(set(grid) | set(PAPER_SPEEDS))
    plan = _plan(opts, speeds)
    runner = Runner(store_path(opts.out), opts.workers, opts.refresh, opts.log)
    summaries: dict[tuple[str, float], list[dict]] = {}
    first = [(n, v) for v in PAPER_SPEEDS for n in NOSES] + [(n, v) for n in NOSES for v in speeds if v not in PAPER_SPEEDS]
    recs = runner.run([(plan.scene(n, v), v in PAPER_SPEEDS) for n, v in first])
    paper: dict[tuple[str, float], dict] = {}
    for (n, v), rec in zip(first, recs):
        summaries[(n, v)] = [rec["summary"]]
        if v in PAPER_SPEEDS:
            paper[(n, v)] = rec
    budget = opts.refine_budget
    added: dict[str, list[float]] = {n: [] for n in NOSES}
    stopped = BUDGET_SPENT
    while budget > 0:
        # the sweep's refinement rule (engine.sweep.next_speeds), looking beyond the grid for a limit it
        # does not bracket
        adds, why = next_speeds(plan, summaries, budget, search_outside=True)
        todo = [(n, v) for n, vs in adds.items() for v in vs]
        if not todo:
            stopped = why
            break
        budget -= len(todo)
        for (n, v), rec in zip(todo, runner.run([(plan.scene(n, v), False) for n, v in todo])):
            summaries[(n, v)] = [rec["summary"]]
            added[n].append(v)
    near: dict[str, list[float]] = {}
    if opts.near_limit_members:
        from engine.ensemble import member_scenes
        from engine.sweep import registration_start

        # the speed of each nose's next ensemble, m/s: V50's estimate from the single runs first (None: done)
        nxt: dict[str, float | None] = {}
        for n in NOSES:
            v50 = nose_document(plan, n, summaries)["ballistic_limit"]["v50"]
            nxt[n] = None if v50 is None else round(float(v50), 2)
        for _ in range(opts.near_limit_points):
            items, keys = [], []
            for n in NOSES:
                w = nxt[n]
                if w is None or not 0 < w <= plan.limit:
                    nxt[n] = None
                    continue
                if (n, w) in summaries:  # a single run there already: the ensemble goes beside it
                    w = round(w + 0.01, 2)
                near.setdefault(n, []).append(w)
                keys += [(n, w)] * opts.near_limit_members
                # fresh lattices per speed, as a sweep's (engine.sweep.registration_start): independent shots
                items += [(sc, False) for sc in member_scenes(plan.scene(n, w), opts.near_limit_members,
                                                              registration_start(w, opts.near_limit_members))]
            for key, rec in zip(keys, runner.run(items)):
                summaries.setdefault(key, []).append(rec["summary"])
            for n in NOSES:
                w = nxt[n]
                if w is None:
                    continue
                got = [s["perforated"] for s in summaries[(n, near[n][-1])]]
                # mixed: the scatter is in view; all perforated: look below; none: above
                nxt[n] = None if 0 < sum(got) < len(got) else round(w - NEAR_LIMIT_STEP if all(got) else w + NEAR_LIMIT_STEP, 2)
    noses = {n: nose_document(plan, n, summaries) for n in NOSES}
    for n in NOSES:
        noses[n]["refinement"] = {"added": added[n]}
    return {"plan": plan, "grid": grid, "speeds": speeds, "paper": paper, "noses": noses, "near_limit": near,
            "refinement_stopped": stopped if opts.refine_budget else "no refinement asked (budget 0)",
            "new_runs": runner.new, "reused_runs": runner.reused, "store": runner.path,
            "stored_wall_s": sum(r["summary"]["wall_time_s"] for r in runner.have.values()
                                 if r["preset"] == opts.preset)}


def paper_cases(paper: dict[tuple[str, float], dict]) -> dict[tuple[str, float], dict]:
    """The numbers the verdicts read, per paper case, from its stored record."""
    out = {}
    for key, rec in paper.items():
        s = rec["summary"]
        h = rec["history"]
        sd = slowdown(h["time"], h["velocity"], s["impact_velocity"], s["velocity_drop"],
                      s["residual_velocity_uncertainty"], s["first_contact_time"])
        out[key] = {"drop": s["velocity_drop"], "u": s["residual_velocity_uncertainty"], **sd,
                    "mode": (s.get("failure") or {}).get("mode"), "perforated": s["perforated"], "decided": s["decided"]}
    return out


# --- figures (matplotlib, Agg) -------------------------------------------------------------------

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def velocity_figure(paper: dict, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110)
    for ax, v in zip(axes, PAPER_SPEEDS):
        for n in NOSES:
            rec = paper[(n, v)]
            s = rec["summary"]
            t = [x * 1e6 for x in rec["history"]["time"]]
            u = s["residual_velocity_uncertainty"]
            ax.plot(t, rec["history"]["velocity"], label=f"{n}: v_r {s['residual_velocity']:.1f}"
                    + (f" ± {u:.1f}" if u else "") + f" m/s ({s['outcome']})")
        ax.set_xlabel("time (µs)")
        ax.set_ylabel("projectile velocity (m/s)")
        ax.set_title(f"impact at {v:g} m/s")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _mirrored(m: dict):
    import numpy as np

    x, y, d = (np.asarray(m[k]) for k in ("x", "y", "damage"))
    if m["symmetry"] in ("half", "quarter"):
        x, y, d = np.concatenate([x, x]), np.concatenate([y, -y]), np.concatenate([d, d])
    if m["symmetry"] == "quarter":
        x, y, d = np.concatenate([x, -x]), np.concatenate([y, y]), np.concatenate([d, d])
    return x, y, d


def damage_figure(paper: dict, noses: Sequence[str], path: Path) -> None:
    """Top view of the final damage (largest over the layers) per nose (rows) and speed (columns)."""
    plt = _plt()
    fig, axes = plt.subplots(len(noses), 2, figsize=(9, 4.2 * len(noses)), dpi=100, squeeze=False, layout="constrained")
    sc = None
    for row, n in zip(axes, noses):
        for ax, v in zip(row, PAPER_SPEEDS):
            rec = paper[(n, v)]
            m = rec["damage_map"]
            x, y, d = _mirrored(m)
            size = (72 * m["dx"] / (0.05 / 4.2)) ** 2  # a marker about one spacing wide at this scale (points^2)
            sc = ax.scatter(x * 1e3, y * 1e3, c=d, s=max(size, 1.0), marker="s", cmap="inferno", vmin=0, vmax=1,
                            linewidths=0)
            s = rec["summary"]
            ax.set_title(f"{n} {v:g} m/s: {s['outcome']}, {(s.get('failure') or {}).get('mode')}\n"
                         f"t = {m['time'] * 1e6:.0f} µs ({m['symmetry']} model, mirrored)", fontsize=9)
            ax.set_aspect("equal")
            ax.set_xlabel("x (mm)")
            ax.set_ylabel("y (mm)")
    if sc is not None:
        fig.colorbar(sc, ax=axes, shrink=0.6, label="damage (largest over the layers), -")
    fig.savefig(path)
    plt.close(fig)


def energy_figure(noses: dict, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    for n, nd in noses.items():
        pts = nd["curve"]
        ax.errorbar([p["impact_velocity"] for p in pts], [p["energy_absorbed"] for p in pts],
                    yerr=[p["energy_absorbed_uncertainty"] or 0.0 for p in pts], fmt="o-", ms=3, capsize=2, label=n)
    ax.set_xlabel("impact velocity (m/s)")
    ax.set_ylabel("energy absorbed 0.5 M (v_i² - v_end²) (J)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# --- the report -------------------------------------------------------------------------------------

def _f(x, fmt: str = ".2f") -> str:
    return "-" if x is None else format(x, fmt)


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows]


def registration_bracket(curve: Sequence[dict]) -> tuple[float | None, float | None]:
    """(highest speed at which no registration member perforated, lowest at which all did), m/s, over the
    curve's ensemble points only (the single runs' lattice left out)."""
    ens = [p for p in curve if p["members"] > 1]
    stop = [p["impact_velocity"] for p in ens if p["perforated_members"] == 0]
    perf = [p["impact_velocity"] for p in ens if p["perforated_members"] == p["members"] - (p.get("undecided_members") or 0)
            and p["perforated_members"] > 0]
    return (max(stop) if stop else None), (min(perf) if perf else None)


def _next_finer(name: str) -> str | None:
    """The first preset after `name` (in engine.presets' order) with a smaller lattice spacing."""
    from engine.presets import PRESET_NAMES, preset

    dx = preset(name).effective_dx
    later = PRESET_NAMES[PRESET_NAMES.index(name) + 1:]
    return next((p for p in later if preset(p).effective_dx < dx), None)


def discretisation_section(opts: Options, paper: dict) -> list[str]:
    """Which lattice the report runs, its calibrated u, the next finer preset's u and, from stored runs of
    the paper's cases on that preset (this report's store or the accuracy studies'), what the drops move by."""
    from engine.presets import preset
    from engine.uncertainty import calibration
    from pdimpact.accuracy import load as load_accuracy
    from pdimpact.accuracy import physics_hash

    s0 = paper[(NOSES[0], PAPER_SPEEDS[0])]["summary"]
    disc = s0["discretisation"]
    here = calibration(preset(opts.preset, NOSES[0], PAPER_SPEEDS[0]))
    lines = ["## 7. Discretisation", "",
             f"Preset `{opts.preset}`: dx = {disc['dx'] * 1e3:.3f} mm ({disc['layers']} layers through the 1 mm sheet), "
             f"horizon {disc['horizon'] * 1e3:.3f} mm (m = {disc['horizon_factor']:.2f}), {disc['family']} family, "
             f"{disc['precision']} precision, {disc['symmetry']} model for the single runs (the registration "
             f"ensembles run the full plate), ductile bonds breaking at s_u = {disc.get('ultimate_stretch', '-')}. "
             f"Calibrated u of a drop on this lattice: "
             + (f"**{here.u_abs:.2f} m/s** ({here.source}; engine {here.engine_version})." if here else "none (uncalibrated).")]
    nxt = _next_finer(opts.preset)
    if nxt is None:
        return lines + ["", "There is no finer preset.", ""]
    there = calibration(preset(nxt, NOSES[0], PAPER_SPEEDS[0]))
    lines += ["", f"The next finer preset, `{nxt}`: calibrated u "
              + (f"{there.u_abs:.2f} m/s ({there.source})." if there else "none.")]
    if preset(nxt).plate != preset(opts.preset).plate:
        return lines + ["", f"`{nxt}` runs another plate than `{opts.preset}` ({preset(nxt).plate} against "
                        f"{preset(opts.preset).plate}): its drops are not this report's cases, so what the numbers "
                        "would move by is not measured here.", ""]
    stored: dict[str, dict] = {}
    if Path(opts.accuracy_store).exists():
        stored.update({h: {"drop": r.get("velocity_drop"), "engine": r.get("engine_version"), "from": "accuracy studies"}
                       for h, r in load_accuracy(Path(opts.accuracy_store)).items() if r.get("velocity_drop") is not None})
    for h, r in load_store(store_path(opts.out)).items():
        stored[h] = {"drop": r["summary"]["velocity_drop"], "engine": r["engine_version"], "from": "this report's store"}
    rows, moves = [], []
    for v in PAPER_SPEEDS:
        for n in NOSES:
            s = paper[(n, v)]["summary"]
            other = stored.get(physics_hash(preset(nxt, n, v)))
            if other is None:
                rows.append([f"{n} {v:g}", f"{s['velocity_drop']:.2f}", "not stored", "-", "-"])
                continue
            move = other["drop"] - s["velocity_drop"]
            moves.append(move)
            rows.append([f"{n} {v:g}", f"{s['velocity_drop']:.2f}", f"{other['drop']:.2f}", f"{move:+.2f}",
                         f"{other['from']}, engine {other['engine']}"])
    lines += ["", f"Drops of the paper's cases on `{opts.preset}` (this report) and on `{nxt}` (stored runs of the same "
              "physics, matched by physics hash), m/s:", ""]
    lines += _table(["case", f"drop, {opts.preset}", f"drop, {nxt}", "move", "source of the finer run"], rows)
    if moves:
        lines += ["", f"At the next finer preset the drops move by {min(moves):+.2f} to {max(moves):+.2f} m/s "
                  f"(mean |move| {sum(abs(m) for m in moves) / len(moves):.2f} m/s over {len(moves)} of "
                  f"{2 * len(NOSES)} cases), against a stated u of {_f(here.u_abs if here else None)} m/s here: "
                  + ("every move is within 2u." if here and all(abs(m) <= 2 * here.u_abs for m in moves)
                     else "some moves exceed 2u." if here else "no u to compare with.")
                  + " Runs of an older engine version are listed as such: they are the finer lattice's drops as "
                    "measured then."]
    else:
        lines += ["", f"No stored run of the paper's cases on `{nxt}`: what the numbers would move by is not measured."]
    lines += ["", "The ballistic limit has no calibration: near the limit lattices disagree by far more than the "
              "calibrated u (docs/stability.md), so V50 and v_bl here are those of this lattice, and their "
              "intervals leave its error out. On the tiny plate, coarse's lattice puts the hemispherical nose's "
              "V50 8-9 m/s above the standard and fine lattices'; on this plate two standard registrations at "
              "36.8 m/s both rebounded, so the shift depends on the plate (docs/ballistics.md, 'The limit on "
              "finer lattices'). A finer preset's sweep was not run for this report.", ""]
    return lines


def write_report(opts: Options, study: dict, wall_s: float, load_start: tuple, load_end: tuple) -> Path:
    from engine.ballistics import absorbed_energy
    from engine.sweep import write_png

    out = Path(opts.out)
    mass = study["plan"].base.projectile.mass  # kg
    plate = study["plan"].base.plate
    from engine.scene import Plate
    figs = out / "validation"
    figs.mkdir(parents=True, exist_ok=True)
    paper, noses = study["paper"], study["noses"]
    velocity_figure(paper, figs / "velocity.png")
    damage_figure(paper, ["hemispherical"], figs / "damage_hemispherical.png")
    damage_figure(paper, list(NOSES), figs / "damage_all.png")
    members_note = "1" + (f" (+{opts.near_limit_members} registrations near V50)" if study["near_limit"] else "")
    write_png({"preset": opts.preset, "members_per_point": members_note, "noses": noses}, str(figs / "ballistic_curve.png"))
    energy_figure(noses, figs / "energy.png")
    cases = paper_cases(paper)
    found = verdicts(cases)
    u = os.uname()
    grid = study["grid"]
    L: list[str] = [
        "# Validation against the paper's findings", "",
        f"Generated by `pdimpact validate --preset {opts.preset}` (engine {__version__}) on "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. Do not edit: run the command again; it reuses the "
        f"stored runs (`{study['store'].relative_to(out) if study['store'].is_relative_to(out) else study['store']}` "
        "under this folder, keyed by physics hash and engine version) and runs only what is missing.", "",
        "The paper: S.R. Kazemi and M. Shakouri, *Perforation study of steel sheet under high velocity impact using "
        "Peridynamic theory*, AUT J. Mech. Eng. 7(2) (2023) 175-184, doi:10.22060/ajme.2023.21808.6046, a bond-based "
        "peridynamic model of the gas-gun tests of K.M. Kpenyigba, T. Jankowiak, A. Rusinek and R. Pesci, *Influence "
        "of projectile shape on dynamic behavior of steel sheet subjected to impact and perforation*, Thin-Walled "
        "Structures 65 (2013) 93-104: a rigid 30 g, 13 mm projectile with a hemispherical, conical (90°) or blunt "
        "nose against a clamped 1 mm mild-steel sheet (40 mm free span). "
        f"These runs: a {plate.thickness * 1e3:g} mm sheet, {plate.span_shape} span of {plate.span_diameter * 1e3:g} mm, "
        f"projectile {study['plan'].base.projectile.mass * 1e3:g} g, {study['plan'].base.projectile.diameter * 1e3:g} mm"
        + (" (the paper's plate)" if plate == Plate() else " (NOT the paper's plate)") + ".", "",
        "## The run", "",
        f"- Machine: {u.sysname} {u.release} {u.machine} ({u.nodename}), {os.cpu_count()} cores; load average "
        f"{load_start[0]:.2f} / {load_start[1]:.2f} / {load_start[2]:.2f} (1 / 5 / 15 min) at the start and "
        f"{load_end[0]:.2f} / {load_end[1]:.2f} / {load_end[2]:.2f} at the end.",
        f"- This call: **{wall_s:.0f} s** wall up to writing this file, {study['new_runs']} run(s) made, "
        f"{study['reused_runs']} reused from the store.",
        f"- The stored runs of preset `{opts.preset}` took {study['stored_wall_s']:.0f} s of run wall time in all "
        "(summed over runs; they ran side by side, one process of one thread per core).",
    ]
    for c in earlier_calls(out, opts.preset):
        L.append(f"- An earlier call, {c['date']}: {c['wall_s']:.0f} s wall for the whole command, {c['new_runs']} run(s) "
                 f"made, {c['reused_runs']} reused; load {c['load_start'][0]:.2f} at the start, {c['load_end'][0]:.2f} "
                 f"at the end ({c['machine']}, {c['cores']} cores).")
    L += [
        f"- Sweep grid: {_f(min(grid), 'g')} to {_f(max(grid), 'g')} m/s ({len(grid)} speeds"
        + (", the paper's 100 and 180 m/s added" if not set(PAPER_SPEEDS) <= set(grid) else "")
        + f"), one run per speed on the preset's own lattice; where the grid does not bracket a nose's limit, half its "
        f"slowest speed (or twice its fastest) is added, and the bracket is bisected until V50's interval is at most "
        f"{opts.tolerance:g} m/s wide (budget {opts.refine_budget} runs; it stopped: {study['refinement_stopped']})"
        + (f"; then {opts.near_limit_members} lattice registrations (full plate) at each nose's V50 estimate and, "
           f"while they all agree, {NEAR_LIMIT_STEP:g} m/s below it (all perforated) or above (none did), up to "
           f"{opts.near_limit_points} speeds: the registration scatter of the limit."
           if opts.near_limit_members else "."),
        "",
    ]
    # 1. velocity histories
    L += ["## 1. Velocity histories (the paper's figs. 9-10)", "", "![velocity histories](validation/velocity.png)", "",
          f"u: one standard uncertainty of the drop (the lattice's calibration, engine/uncertainty.py). Slowdown time "
          f"tau: from first contact until the projectile has lost {SLOWDOWN_FRACTION:.0%} of its drop; mean "
          "deceleration a = 0.9 drop / tau with its u (the drop's relative u and the history's row interval).", ""]
    rows = []
    for v in PAPER_SPEEDS:
        for n in NOSES:
            s, c = paper[(n, v)]["summary"], cases[(n, v)]
            conf = "" if s["outcome_confidence"] == "high" else f" ({s['outcome_confidence']} confidence)"
            rows.append([f"{n} {v:g}", s["outcome"] + conf,
                         f"{s['residual_velocity']:.2f}", f"{s['velocity_drop']:.2f} ± {_u(s['residual_velocity_uncertainty'])}",
                         _f(None if c["tau"] is None else c["tau"] * 1e6, ".1f"),
                         "-" if c["decel"] is None else f"{c['decel'] / 1e6:.3f} ± {_u(c['decel_u'], 1e6)}",
                         _f(None if s["decided_time"] is None else s["decided_time"] * 1e6, ".0f")])
    L += _table(["case (m/s)", "outcome", "v_r (m/s)", "drop ± u (m/s)", "tau (µs)", "a ± u (m/s per µs)",
                 "decided at (µs)"], rows) + [""]
    # 2. damage
    L += ["## 2. Damage (the paper's figs. 7-8)", "",
          "The plate seen from above at the end of the run (the last snapshot): per lattice column the largest damage "
          "(1 - intact / initial bonds) over the layers, in the undeformed sheet; a mirrored model is drawn with its "
          "mirror images. Material that left (a plug, fragments) is drawn where it was in the sheet.", "",
          "![damage, hemispherical nose](validation/damage_hemispherical.png)", "",
          "All three noses: [damage_all.png](validation/damage_all.png).", ""]
    # 3. ballistic curves
    L += ["## 3. Ballistic curves (the paper's fig. 6)", "", "![ballistic curves](validation/ballistic_curve.png)", "",
          "V50 from every run as a shot (probit, profile-likelihood 95 % interval; separated shots: the bracket's "
          "midpoint, the profile interval with the spread free); v_bl from the Lambert-Jonas fit "
          "v_r = a (v_i^p - v_bl^p)^(1/p) to the perforated points weighted by their u (docs/ballistics.md). "
          "**One run per speed on one lattice cannot show the "
          "registration scatter**: a bracket of single runs is that lattice's. The registration ensemble at the V50 "
          "estimate (and a step from it) makes those shots scatter where they do; every one counts in V50.", ""]
    rows = []
    for n, nd in noses.items():
        lim, ri, br = nd["ballistic_limit"], nd["recht_ipson"], nd["ballistic_limit"]["bracket"]
        lo, hi = lim["interval"]
        fit = (f"{ri['v_bl']:.1f} ± {ri['v_bl_u']:.1f} (95 %: {ri['v_bl_interval'][0]:.1f}-{ri['v_bl_interval'][1]:.1f}); "
               f"a {ri['a']:.3f} ± {ri['a_u']:.3f}, p {ri['p']:.2f}"
               + (f" ± {ri['p_u']:.2f}" if ri.get("p_u") is not None else " (fixed)")
               + f"; chi2 {ri['chi2']:.1f} / {ri['dof']}") if ri.get("fitted") else f"no fit ({ri.get('reason')})"
        near = study["near_limit"].get(n)
        ens = [p for p in nd["curve"] if p["members"] > 1]
        ens_txt = "; ".join(f"{p['perforated_members']} of {p['members']} perforated at {p['impact_velocity']:g} m/s"
                            for p in ens) or "-"
        rows.append([n, f"{_f(br['highest_without_perforation'], 'g')} / {_f(br['lowest_all_perforated'], 'g')}",
                     f"{_f(lim['v50'], '.1f')} ({_f(lo, '.1f')} to {_f(hi, '.1f')}; {lim['method']}, {lim['shots']} shots)",
                     fit, nd["limit_agreement"]["note"], ens_txt if near is not None else "not run"])
    L += _table(["nose", "bracket (m/s): highest stopped / lowest all perforated", "V50 (m/s, 95 % interval)",
                 "v_bl ± u (m/s) and the fit", "V50 against v_bl", "registration ensemble"], rows) + [""]
    notes = []
    for n, nd in noses.items():
        lo_r, hi_r = registration_bracket(nd["curve"])
        lim = nd["ballistic_limit"]
        if lo_r is None and hi_r is None:
            continue
        width = f", {hi_r - lo_r:.2f} m/s wide" if lo_r is not None and hi_r is not None else ""
        inside = ("" if lim["v50"] is None or lo_r is None or hi_r is None else
                  "; V50 of all shots lies inside it" if lo_r <= lim["v50"] <= hi_r else "; V50 of all shots lies OUTSIDE it")
        notes.append(f"{n}: the registrations alone bracket the limit between {_f(lo_r, 'g')} and {_f(hi_r, 'g')} m/s"
                     f"{width}{inside}")
    if notes:
        L += ["**Registration scatter.** " + "; ".join(notes) + ". Where the shots stay separated (every stopped shot "
              "slower than every perforating one), V50's interval is the profile one with the spread free, over shots "
              "that mix the single runs' lattice with shifted ones: it takes them as independent, which runs on one "
              "lattice are not; the registrations' own bracket above is the wider statement of where the limit lies "
              "on this discretisation.", ""]
    for n, nd in noses.items():
        L += [f"<details><summary>{n}: every point</summary>", ""]
        L += _table(["v_i (m/s)", "runs", "perforated", "v_r ± u (m/s)", "E_abs ± u (J)", "failure", "decided"],
                    [[f"{p['impact_velocity']:g}", str(p["members"]), str(p["perforated_members"]),
                      (f"{p['residual_velocity']:.2f} ± {_u(p['residual_velocity_uncertainty'])}"
                       if p["perforated_members"] else "-"),
                      f"{p['energy_absorbed']:.2f} ± {_u(p['energy_absorbed_uncertainty'])}",
                      str(p["failure_mode"]), "yes" if p["decided"] else "NO"] for p in nd["curve"]])
        L += ["", "</details>", ""]
    # 4. energy
    L += ["## 4. Absorbed energy", "", "![absorbed energy](validation/energy.png)", "",
          "E = 0.5 M (v_i² - v_r²), the projectile's kinetic energy lost, u_E = M v_r u (docs/ballistics.md); the ledger "
          "at the end of the run (whole plate, J) says where it went.", ""]
    rows = []
    for v in PAPER_SPEEDS:
        for n in NOSES:
            rec = paper[(n, v)]
            s, led = rec["summary"], rec["ledger_end"]
            e, ue = absorbed_energy(mass, v, s["residual_velocity"], s["residual_velocity_uncertainty"])
            rows.append([f"{n} {v:g}", f"{e:.2f} ± {_u(ue)}", f"{led['plastic']:.2f}", f"{led['broken']:.2f}",
                         f"{led['ke_plate']:.2f}", f"{led['elastic']:.2f}", f"{led['contact_loss']:.2f}"])
    L += _table(["case (m/s)", "E_abs ± u (J)", "plastic work", "broken bonds", "plate kinetic", "elastic",
                 "contact loss"], rows) + [""]
    # 5. failure
    L += ["## 5. Failure mode per case", "",
          "From each run's final state (engine/failure.py; docs/ballistics.md): petals counted on a mirrored model "
          "respect its mirrors.", ""]
    rows = []
    for v in PAPER_SPEEDS:
        for n in NOSES:
            f = paper[(n, v)]["summary"].get("failure") or {}
            rows.append([f"{n} {v:g}", str(f.get("mode")), _f(None if f.get("plug_mass") is None else f["plug_mass"] * 1e3),
                         _f(None if f.get("plug_diameter") is None else f["plug_diameter"] * 1e3, ".1f"),
                         f"{_f(f.get('petals'), 'd')} ({f.get('petals_counted_on')})",
                         _f(None if f.get("hole_diameter") is None else f["hole_diameter"] * 1e3, ".1f"),
                         _f(None if f.get("bulge_depth") is None else f["bulge_depth"] * 1e3, ".1f")])
    L += _table(["case (m/s)", "mode", "plug (g)", "plug diameter (mm)", "petals", "hole (mm)", "bulge (mm)"], rows) + [""]
    counts = []
    for n, nd in noses.items():
        perf = [p for p in nd["curve"] if p["perforated_members"] and p["members"] == 1]
        by: dict[str, int] = {}
        for p in perf:
            by[str(p["failure_mode"])] = by.get(str(p["failure_mode"]), 0) + 1
        counts.append(f"{n}: " + ", ".join(f"{k} {c}" for k, c in sorted(by.items())) + f" (of {len(perf)})")
    L += ["Over the sweep's perforated single runs: " + "; ".join(counts) + ".", ""]
    # 6. verdicts
    L += ["## 6. Verdicts", "",
          f"A difference is resolved when it exceeds {K:g} sqrt(u1² + u2²), u1 and u2 the two values' standard "
          "uncertainties (coverage factor k = 2, about 95 %; JCGM 100:2008). 'Largest' holds when the value exceeds "
          "each other by a resolved difference and does not hold when another exceeds it by one. 'Nearly equal' does "
          "not hold when a pair differs by a resolved difference, and holds only when none does and the band "
          "2 sqrt(u1² + u2²) is narrower than the contrast the paper draws at 100 m/s (the largest difference of the "
          "drops there): a wider band could hide a difference that large. A failure mode is read only from a "
          "decided perforation.", ""]
    L += _table(["finding (the paper)", "verdict", "numbers (± one standard uncertainty)"],
                [[f"({d['finding']}) {d['claim']}", f"**{d['verdict']}**", d["numbers"]] for d in found]) + [""]
    L += discretisation_section(opts, paper)
    L += ["## Sources", "",
          "- S.R. Kazemi, M. Shakouri, AUT J. Mech. Eng. 7(2) (2023) 175-184 (the findings, figs. 6-10).",
          "- K.M. Kpenyigba, T. Jankowiak, A. Rusinek, R. Pesci, Thin-Walled Structures 65 (2013) 93-104 (the tests).",
          "- JCGM 100:2008, Evaluation of measurement data: Guide to the expression of uncertainty in measurement "
          "(combined and expanded uncertainty, rectangular distributions).",
          "- V50, Lambert-Jonas and Recht-Ipson: the sources in docs/ballistics.md.", ""]
    L += ["## Summary", ""]
    for n, nd in noses.items():
        lim, ri = nd["ballistic_limit"], nd["recht_ipson"]
        lo, hi = lim["interval"]
        bl = (f"v_bl {ri['v_bl']:.1f} ± {ri['v_bl_u']:.1f} m/s (95 %: {ri['v_bl_interval'][0]:.1f} to "
              f"{ri['v_bl_interval'][1]:.1f})") if ri.get("fitted") else "no v_bl"
        lo_r, hi_r = registration_bracket(nd["curve"])
        reg = ("" if lo_r is None and hi_r is None else
               f"; the registrations bracket it between {_f(lo_r, 'g')} and {_f(hi_r, 'g')} m/s")
        L.append(f"- {n}: V50 {_f(lim['v50'], '.1f')} m/s (95 %: {_f(lo, '.1f')} to {_f(hi, '.1f')}, {lim['method']}); "
                 f"{bl}{reg}.")
    L += [f"- ({d['finding']}) {d['claim']}: **{d['verdict']}**." for d in found]
    L += [f"- Wall time: this call {wall_s:.0f} s ({study['new_runs']} runs made)"
          + "".join(f"; the call of {c['date']} {c['wall_s']:.0f} s ({c['new_runs']} runs)"
                    for c in earlier_calls(out, opts.preset))
          + f", preset `{opts.preset}`, {os.cpu_count()} cores shared with other work (load above).", ""]
    path = out / "validation.md"
    path.write_text("\n".join(L))
    return path


def calls_path(out: Path) -> Path:
    return Path(out) / "validation" / "calls.jsonl"


def earlier_calls(out: Path, preset_name: str) -> list[dict]:
    """The calls logged before this one for the preset that made runs (their wall time is the report's cost)."""
    path = calls_path(out)
    if not path.exists():
        return []
    calls = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    return [c for c in calls if c["preset"] == preset_name and c["new_runs"] > 0]


def validate(opts: Options) -> dict[str, Any]:
    """Run what is missing and write the report; returns the study with `report` and `wall_s`. Each call
    is logged (OUT/validation/calls.jsonl: date, wall time, runs made and reused, load, machine)."""
    t0 = time.perf_counter()
    load_start = os.getloadavg()
    started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    study = run_study(opts)
    study["verdicts"] = verdicts(paper_cases(study["paper"]))
    wall = time.perf_counter() - t0
    study["report"] = write_report(opts, study, wall, load_start, os.getloadavg())
    study["wall_s"] = time.perf_counter() - t0
    u = os.uname()
    call = {"date": started, "preset": opts.preset, "engine_version": __version__, "wall_s": round(study["wall_s"], 1),
            "new_runs": study["new_runs"], "reused_runs": study["reused_runs"], "load_start": list(load_start),
            "load_end": list(os.getloadavg()), "machine": f"{u.sysname} {u.release} {u.machine} ({u.nodename})",
            "cores": os.cpu_count(), "velocities": list(opts.velocities), "refine_budget": opts.refine_budget,
            "near_limit_members": opts.near_limit_members}
    with calls_path(opts.out).open("a") as f:
        f.write(json.dumps(call) + "\n")
    return study

