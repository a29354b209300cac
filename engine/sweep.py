"""Ballistic sweeps: one or more noses over a set of impact speeds, each point one run or an ensemble
of lattice registrations, run side by side (ensemble_pool.run_many); per nose the curve, the
bracket, V50 with its interval, the Recht-Ipson / Lambert-Jonas fit and the absorbed energy
(engine.ballistics), optionally refined inside the bracket until V50's interval is narrow enough.

The plan is checked before anything runs (SweepError names the flag and what is allowed); members
run in chunks so that a large sweep holds only the summaries of the runs it has finished.
docs/ballistics.md describes the output.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from . import ballistics as B
from .scene import Scene, with_overrides

MAX_SWEEP_MEMBERS = 2000   # runs in one sweep (points x members, plus a refinement's budget)
DEFAULT_TOLERANCE = 2.0    # m/s: --refine-limit stops once V50's 95 % interval is at most this wide
DEFAULT_BUDGET = 48        # runs --refine-limit may add in all (every nose together)
SPEED_RESOLUTION = 0.1     # m/s: refinement adds no speed closer than this to one already run
STEP_OUT = 0.05            # of the speed: how far a refinement steps beyond the tested range
MAX_SPEED = 1500.0         # m/s, the scene schema's bound on projectile.impact_velocity
CHUNK_PER_WORKER = 4       # runs handed to the pool at a time, per worker (bounds the Results held)


class SweepError(ValueError):
    """Bad sweep input: `flag` names the option, the message says what is allowed."""

    def __init__(self, flag: str, message: str):
        super().__init__(f"{flag}: {message}")
        self.flag = flag


def _number(text: str, spec: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise SweepError("--velocities", f"'{spec}' is not a list V1,V2,... or a range A:B:STEP of speeds in "
                                         f"m/s ('{text}' is not a number)") from None
    if not math.isfinite(x):
        raise SweepError("--velocities", f"'{spec}': speeds must be finite numbers, m/s")
    return x


def parse_velocities(specs: Sequence[str]) -> list[float]:
    """Speeds (m/s, sorted, without repeats) from ranges A:B:STEP (A to B inclusive, STEP > 0) and
    lists V1,V2,...; raises SweepError naming --velocities."""
    out: set[float] = set()
    if not specs:
        raise SweepError("--velocities", "give at least one range A:B:STEP or list V1,V2,... (m/s)")
    for spec in specs:
        text = spec.strip()
        if ":" in text:
            parts = text.split(":")
            if len(parts) != 3:
                raise SweepError("--velocities", f"'{spec}': a range is A:B:STEP (m/s), e.g. 30:200:10")
            a, b, step = (_number(t, spec) for t in parts)
            if step <= 0:
                raise SweepError("--velocities", f"'{spec}': the step must be > 0 m/s")
            if a > b:
                raise SweepError("--velocities", f"'{spec}': empty range (A = {a:g} must not exceed B = {b:g})")
            span = (b - a) / step + 1e-9  # inf for a step far below the range: no count to take
            if not math.isfinite(span) or span > 1e15:  # past 1e15 the count is no figure to print
                raise SweepError("--velocities", f"'{spec}' holds over {MAX_SWEEP_MEMBERS} speeds: a sweep is capped "
                                                 f"at {MAX_SWEEP_MEMBERS} runs")
            count = int(math.floor(span)) + 1
            if count > MAX_SWEEP_MEMBERS:
                raise SweepError("--velocities", f"'{spec}' holds {count} speeds: a sweep is capped at "
                                                 f"{MAX_SWEEP_MEMBERS} runs")
            out.update(round(a + i * step, 10) for i in range(count))
        else:
            items = [t for t in text.split(",") if t.strip()]
            if not items:
                raise SweepError("--velocities", f"'{spec}': empty list; give V1,V2,... or A:B:STEP (m/s)")
            out.update(_number(t.strip(), spec) for t in items)
    return sorted(out)


def speed_limit(scene: Scene) -> float:
    """The fastest impact the scene's discretisation allows, m/s: the projectile moves at most dx/4
    per time step (model.check_time_step), and the schema's bound."""
    from .model import stable_dt_bound

    dt = scene.numerics.dt if scene.numerics.dt is not None else scene.numerics.dt_safety * stable_dt_bound(scene)
    return min(MAX_SPEED, 0.25 * scene.effective_dx / dt)


@dataclass
class Plan:
    """What a sweep runs: the base scene (nose and speed replaced per point), the noses, the speeds,
    runs per point (1: the scene itself; N >= 2: an ensemble of N lattice registrations)."""
    base: Scene
    noses: list[str]
    speeds: list[float]
    members: int = 1
    refine: bool = False
    tolerance: float = DEFAULT_TOLERANCE
    budget: int = DEFAULT_BUDGET
    link: str = "probit"
    workers: int | None = None
    limit: float = field(default=0.0, init=False)  # m/s, fastest allowed speed (set by check)

    def runs(self) -> int:
        """Runs the plan may take in all: every point's members, plus a refinement's budget."""
        return len(self.noses) * len(self.speeds) * self.members + (self.budget if self.refine else 0)

    def check(self) -> None:
        """Raises SweepError naming the flag when the plan cannot run."""
        from .ensemble import MAX_MEMBERS
        from .errors import SceneError
        from .model import check_time_step, lowest_impact_velocity, stable_dt_bound

        if not self.noses:
            raise SweepError("--nose", "give at least one nose")
        if not (self.members == 1 or 2 <= self.members <= MAX_MEMBERS):
            raise SweepError("--ensemble", f"{self.members} members per point (allowed: 1, or 2 to {MAX_MEMBERS})")
        if self.workers is not None and self.workers < 1:
            raise SweepError("--workers", "at least 1")
        if self.refine and not self.tolerance > 0:
            raise SweepError("--tolerance", f"{self.tolerance} m/s: must be > 0")
        if self.refine and self.budget < self.members:
            raise SweepError("--budget", f"{self.budget} runs cannot hold one refined point of {self.members} "
                                         f"member(s): at least {self.members}")
        if self.link not in B.LINKS:
            raise SweepError("--link", f"'{self.link}' (allowed: {', '.join(B.LINKS)})")
        try:
            check_time_step(self.base, stable_dt_bound(self.base))
        except SceneError as e:
            raise SweepError("--set", str(e)) from None
        self.limit = speed_limit(self.base)
        lowest = lowest_impact_velocity(self.base)
        bad = [v for v in self.speeds if not lowest <= v <= self.limit]
        if bad:
            raise SweepError("--velocities", f"{bad[0]:g} m/s is outside the allowed range {lowest:.4g} <= v <= "
                                             f"{self.limit:.4g} m/s for this scene (preset {self.base.preset}: the "
                                             f"nose must advance one spacing before the cap, {self.base.cap_time:g} "
                                             f"s (numerics.max_time or end_time), and may move at most dx/4 per "
                                             f"time step)")
        if self.runs() > MAX_SWEEP_MEMBERS:
            extra = f" + a refinement budget of {self.budget}" if self.refine else ""
            raise SweepError("--velocities", f"the sweep takes {self.runs()} runs ({len(self.noses)} nose(s) x "
                                             f"{len(self.speeds)} speed(s) x {self.members} member(s){extra}), over "
                                             f"the cap of {MAX_SWEEP_MEMBERS} runs: fewer speeds, noses or members")
        for nose in self.noses:  # every point's scene must validate (nose names, the schema's ranges)
            try:
                self.scene(nose, self.speeds[-1])
            except ValueError as e:
                raise SweepError("--nose", str(e)) from None

    def scene(self, nose: str, speed: float) -> Scene:
        return with_overrides(self.base, {"projectile": {"nose": nose, "impact_velocity": float(speed)}})

    def member_scenes(self, nose: str, speed: float) -> list[Scene]:
        """The point's runs: the scene itself, or members on registrations of their own speed's."""
        from .ensemble import member_scenes

        sc = self.scene(nose, speed)
        return [sc] if self.members == 1 else member_scenes(sc, self.members, registration_start(speed, self.members))


def registration_start(speed: float, members: int) -> int:
    """Where a sweep point's members start in the registration sequence: a block of its own per
    speed (to 1 mm/s). The same N lattices at every speed would make each lattice's own limit a
    hidden common factor of all its shots: the V50 fit takes shots as independent, and its interval
    would then narrow with the number of speeds, not of lattices (docs/ballistics.md, "Why fresh
    lattices per speed"). Fresh lattices make every shot an independent draw of the registration."""
    return members * int(round(speed * 1000.0))


ProgressFn = Callable[[int, int, str], None]  # (runs done, runs planned so far, what finished)


def point(plan: Plan, nose: str, speed: float, summaries: list[dict]) -> dict[str, Any]:
    """One point of a curve from its members' summaries (plain dicts: the CLI's runs or the
    service's member jobs)."""
    from .ensemble import aggregate, shot_tally

    scene = plan.scene(nose, speed)
    s = summaries[0] if len(summaries) == 1 else aggregate(scene, summaries)
    n = len(summaries)
    k, decided, (lo, hi) = shot_tally(summaries)
    undecided = n - decided  # no outcome: not a shot
    u = s["residual_velocity_uncertainty"]
    mass = scene.projectile.mass
    if not s["decided"]:  # a member still moving at the cap: what the sheet took so far, at least
        v_end, u_end = abs(s["residual_velocity"]), None
        basis = ("undecided: the largest speed at the cap or through the sheet, an upper bound (the energy is "
                 "a lower bound)")
    elif k:  # the perforated members' mean residual velocity, as the curve shows it
        v_end, u_end, basis = s["residual_velocity"], u, "residual velocity (mean of the perforated members)"
    elif s.get("rebound_velocity") is not None:
        v_end, u_end, basis = abs(s["rebound_velocity"]), None, "rebound speed (no u stated)"
    else:
        v_end, u_end, basis = 0.0, None, "stopped"
    e, ue = B.absorbed_energy(mass, speed, v_end, u_end)
    fail = s.get("failure") or {}
    return {"nose": nose, "impact_velocity": speed, "members": n, "perforated_members": k,
            "undecided_members": undecided,
            "perforation_probability": k / decided if decided else None,
            "perforation_interval": [lo, hi], "outcome": s["outcome"],
            # undecided: the upper bound its energy is computed from, with or without a perforated member
            "residual_velocity": s["residual_velocity"] if k or not s["decided"] else 0.0,
            "residual_velocity_uncertainty": u if k else None,
            "rebound_velocity": s.get("rebound_velocity"), "decided": s["decided"],
            "outcome_confidence": s.get("outcome_confidence"),
            "energy_absorbed": e, "energy_absorbed_uncertainty": ue, "energy_basis": basis,
            "failure_mode": fail.get("mode"), "plug_mass": fail.get("plug_mass"), "petals": fail.get("petals"),
            "petals_counted_on": fail.get("petals_counted_on"), "hole_diameter": fail.get("hole_diameter"),
            "wall_time_s": sum(m["wall_time_s"] for m in summaries), "scene_hash": scene.scene_hash(),
            "warnings": s["warnings"]}


def analyse(nose: str, points: list[dict], mass: float, link: str = "probit") -> dict[str, Any]:
    """A nose's curve (points sorted by speed), bracket, V50, curve fit, energy and their agreement."""
    pts = sorted(points, key=lambda p: p["impact_velocity"])
    speeds, perf = B.shots_of(pts)
    v50 = B.v50_fit(speeds, perf, link)
    br = B.bracket(speeds, perf)
    # an undecided point's residual velocity is an upper bound, not a measurement: no point of the fit
    through = [p for p in pts if p["perforated_members"] > 0 and p["decided"]]
    ri = B.recht_ipson_fit([p["impact_velocity"] for p in through], [p["residual_velocity"] for p in through],
                           [p["residual_velocity_uncertainty"] for p in through])
    if ri.get("fitted"):
        ri["residual_points"] = [p["impact_velocity"] for p in through]
    return {
        "nose": nose, "projectile_mass": mass, "curve": pts,
        "ballistic_limit": {"bracket": br, "v50": v50["v50"], "interval": v50["interval"], "level": v50["level"],
                            "method": v50["method"], "fit": link, "spread": v50["spread"], "shots": v50["shots"],
                            "perforating_shots": v50["perforating_shots"], "unit": "m/s"},
        "recht_ipson": ri, "limit_agreement": B.limit_agreement(v50, ri),
        "energy_absorbed": [{"impact_velocity": p["impact_velocity"], "energy": p["energy_absorbed"],
                             "uncertainty": p["energy_absorbed_uncertainty"], "basis": p["energy_basis"],
                             "unit": "J"} for p in pts],
    }


def _width(limit: dict[str, Any]) -> float:
    lo, hi = limit["interval"]
    return math.inf if lo is None or hi is None else hi - lo


def tolerance_met(limit: dict[str, Any], tolerance: float) -> bool:
    """V50's interval is at most `tolerance` wide and rests on an estimated spread. A separated
    bracket's interval (no spread: s -> 0) is the bracket itself once 3 shots bound each side,
    however narrow beside the true scatter, and bisecting until one is narrow enough selects chance
    separations (docs/ballistics.md, "Refinement's coverage"). So a separated bracket never meets it."""
    return _width(limit) <= tolerance and not limit["method"].startswith("bracket")


def propose(limit: dict[str, Any], tested: Sequence[float], top: float, bottom: float = 0.0) -> list[float]:
    """Speeds to add (m/s) where V50's interval is still too wide: V50's estimate (for a separated
    bracket its midpoint: bisection); where that was run already (both outcomes at one speed, or an
    estimate on a tested speed), the midpoints between it and its tested neighbours, or STEP_OUT of
    it beyond the tested range on a side with no neighbour. Nothing within SPEED_RESOLUTION of a
    tested speed, nor outside `bottom` to `top`; nothing where every shot had one outcome (no V50 to refine)."""
    if limit["v50"] is None:
        return []
    runs = sorted(set(tested))

    def fresh(v: float) -> bool:
        return 0 < v and bottom <= v <= top and all(abs(v - t) >= SPEED_RESOLUTION for t in runs)

    c = round(float(limit["v50"]), 3)
    if fresh(c):
        return [c]
    below = [t for t in runs if t < c - 0.5 * SPEED_RESOLUTION]
    above = [t for t in runs if t > c + 0.5 * SPEED_RESOLUTION]
    out = [round(0.5 * (c + below[-1]) if below else c * (1.0 - STEP_OUT), 3),
           round(0.5 * (c + above[0]) if above else c * (1.0 + STEP_OUT), 3)]
    return [v for v in out if fresh(v)]


def outside(limit: dict[str, Any], tested: Sequence[float], top: float, bottom: float = 0.0) -> list[float]:
    """A speed (m/s) to look for a limit the tested speeds do not bracket: half the slowest where every
    shot perforated (at least `bottom`), twice the fastest (at most `top`) where none did; nothing where
    the shots had both outcomes or the speed was run already."""
    if limit["v50"] is not None or not tested or not limit["shots"]:
        return []
    if 0 < limit["perforating_shots"] < limit["shots"]:
        return []  # both outcomes but no V50 (no increasing law fits): the limit lies among the tested speeds
    if limit["perforating_shots"] == limit["shots"]:
        v = round(max(0.5 * min(tested), bottom), 3)
    else:
        v = round(min(2.0 * max(tested), top), 3)
    return [v] if all(abs(v - t) >= SPEED_RESOLUTION for t in tested) else []


def run_sweep(plan: Plan, progress: ProgressFn | None = None,
              should_stop: Callable[[], bool] | None = None) -> dict[str, Any]:
    """Run the plan (Plan.check first) and return the sweep's document (docs/ballistics.md)."""
    from .ensemble_pool import default_workers, run_many

    plan.check()
    t0 = time.perf_counter()
    summaries: dict[tuple[str, float], list[dict]] = {}
    done = [0]
    planned = [0]
    failed: list[dict[str, Any]] = []

    def run_points(points: list[tuple[str, float]]) -> None:
        jobs = [(nose, v, sc) for nose, v in points for sc in plan.member_scenes(nose, v)]
        planned[0] += len(jobs)
        workers = plan.workers or default_workers(len(jobs))
        chunk = max(1, CHUNK_PER_WORKER * workers)
        for start in range(0, len(jobs), chunk):
            part = jobs[start:start + chunk]
            base = done[0]

            def hear(fraction: float, _t: float, part: list = part, base: int = base) -> None:
                now = base + int(round(fraction * len(part)))
                if progress is not None and done[0] < now < base + len(part):  # the chunk's end is said below
                    done[0] = now
                    progress(done[0], planned[0], "")
            stops: list[tuple[int, str]] = []
            results = run_many([sc for _, _, sc in part], plan.workers, hear, should_stop, failed=stops)
            for (nose, v, _), r in zip(part, results):
                got = summaries.setdefault((nose, v), [])  # a speed tried is tested, even with no run left
                if r is not None:
                    got.append(r.summary())
            failed.extend({"nose": part[k][0], "impact_velocity": part[k][1],
                           "registration": list(part[k][2].numerics.registration), "error": msg}
                          for k, msg in sorted(stops))  # plan order, as the service lists them (the pool's is finish order)
            done[0] = base + len(part)
            del results  # the Results (snapshots) go; the summaries stay
            if progress is not None:
                last = part[-1]
                progress(done[0], planned[0], f"up to {last[0]} {last[1]:g} m/s")

    run_points([(n, v) for n in plan.noses for v in plan.speeds])
    refinement: dict[str, list[dict[str, Any]]] = {n: [] for n in plan.noses}
    budget = plan.budget if plan.refine else 0
    stopped = "" if plan.refine else "not asked"
    while plan.refine:
        todo, stopped = next_speeds(plan, summaries, budget)
        if not todo:
            break
        budget -= sum(len(vs) for vs in todo.values()) * plan.members
        run_points([(nose, v) for nose, vs in todo.items() for v in vs])
        record_round(plan, summaries, todo, refinement)
    return document(plan, summaries, done[0], time.perf_counter() - t0, refinement,
                    budget if plan.refine else None, stopped, failed)


WITHIN_TOLERANCE = "every nose's V50 interval is within the tolerance"
NO_SPEED_LEFT = "no speed left to add inside the bracket (see each nose's refinement)"
NO_BRACKET = ("a nose's shots give no V50 to refine (every shot one outcome, or no law that grows with speed "
              "fits them): add speeds beyond the grid")
BUDGET_SPENT = "the refinement budget is spent"
CAPPED = ("a nose's runs reach the cap undecided at a speed inside its bracket (no shots there, and bisecting "
          "towards them adds more): raise numerics.max_time")
GUARDED = ("a guard stopped every run of a nose at a speed inside its bracket (failed_runs: no shots there, and "
           "bisecting towards them adds more): for the energy guard lower numerics.dt_safety or use a finer "
           "numerics.dx, for the drift guard move projectile.axis_x or use a larger plate.span_diameter")


def _in_bracket(limit: dict[str, Any], v: float) -> bool:
    """Whether speed v (m/s) lies in a nose's bracket (its open sides unbounded): where refinement bisects."""
    br = limit["bracket"]
    lo, hi = br["highest_without_perforation"], br["lowest_all_perforated"]
    a, b = -math.inf if lo is None else lo, math.inf if hi is None else hi
    return min(a, b) <= v <= max(a, b)  # min/max: an unordered bracket is still the span between its ends


def next_speeds(plan: Plan, summaries: dict[tuple[str, float], list[dict]],
                budget_left: int, search_outside: bool = False) -> tuple[dict[str, list[float]], str]:
    """A refinement's next round from the points run so far (summaries by (nose, speed m/s)): the
    speeds to add per nose (propose, for each nose whose V50 interval is wider than the tolerance;
    at most budget_left runs in all, nose by nose), or none and why the refinement stops. What
    run_sweep's loop and the service's refining sweeps (service.jobs.sweeps) both ask; pdimpact
    validate asks with search_outside, which looks beyond the tested speeds (outside) for a limit
    they do not bracket instead of stopping there (a sweep's contract: NO_BRACKET)."""
    from .model import lowest_impact_velocity

    todo: list[tuple[str, float]] = []
    within, unbracketed, capped, guarded = True, False, False, False
    bottom = lowest_impact_velocity(plan.base)
    for nose in plan.noses:
        limit = _nose(plan, nose, summaries)["ballistic_limit"]
        if tolerance_met(limit, plan.tolerance):
            continue
        within = False
        # a speed inside the bracket with no shot: its every run reached the cap (the limit's neighbourhood
        # outlasts the cap; tiny at the standard lattice: 12 of a 16-run budget went undecided at 31-32.5
        # m/s) or a guard stopped every one (failed_runs): bisecting adds more such runs, so stop this
        # nose. A shotless speed outside the bracket is where bisection never goes: no reason to stop.
        here = [ms for (n, v), ms in summaries.items() if n == nose and _in_bracket(limit, v)]
        if any(ms and not any(m["decided"] for m in ms) for ms in here):
            capped = True
            continue
        if any(not ms for ms in here):
            guarded = True
            continue
        unbracketed |= limit["v50"] is None
        tested = [v for (n, v) in summaries if n == nose]
        todo += [(nose, v) for v in propose(limit, tested, plan.limit, bottom)
                 or (outside(limit, tested, plan.limit, bottom) if search_outside else [])]
    if not todo:
        return {}, (WITHIN_TOLERANCE if within else CAPPED if capped else GUARDED if guarded
                    else NO_BRACKET if unbracketed else NO_SPEED_LEFT)
    fit = budget_left // plan.members
    if fit == 0:
        return {}, BUDGET_SPENT
    out: dict[str, list[float]] = {}
    for nose, v in todo[:fit]:
        out.setdefault(nose, []).append(v)
    return out, ""


def record_round(plan: Plan, summaries: dict[tuple[str, float], list[dict]], added: dict[str, list[float]],
                 refinement: dict[str, list[dict[str, Any]]]) -> None:
    """Append a finished round (the speeds next_speeds gave, now in summaries) to each nose's
    refinement record: the speed added and V50 with its interval once the round ran."""
    for nose, speeds in added.items():
        lim = _nose(plan, nose, summaries)["ballistic_limit"]
        refinement.setdefault(nose, []).extend({"added": v, "v50": lim["v50"], "interval": lim["interval"]}
                                               for v in speeds)


def document(plan: Plan, summaries: dict[tuple[str, float], list[dict]], runs: int, wall_time_s: float,
             refinement: dict[str, list[dict[str, Any]]] | None = None, budget_left: int | None = None,
             stopped: str | None = "not asked", failed: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """The sweep's document (docs/ballistics.md) from the summaries of the runs that finished, by
    (nose, speed): what run_sweep returns and what the service serves for a sweep of member jobs
    (there, partial while members run). A nose without a finished point has an empty curve.
    failed: the runs a guard stopped (nose, impact_velocity, registration, error): no shots."""
    failed = failed or []
    if not plan.limit:
        plan.limit = speed_limit(plan.base)
    refinement = refinement if refinement is not None else {n: [] for n in plan.noses}
    out_noses = {}
    for nose in plan.noses:
        doc = _nose(plan, nose, summaries)
        lim = doc["ballistic_limit"]
        doc["refinement"] = {"asked": plan.refine, "tolerance": plan.tolerance if plan.refine else None,
                             "added": refinement.get(nose, []),
                             "interval_width": None if math.isinf(_width(lim)) else _width(lim),
                             "met": tolerance_met(lim, plan.tolerance) if plan.refine else None}
        out_noses[nose] = doc
    warnings = []
    undecided = sum(p["undecided_members"] for nd in out_noses.values() for p in nd["curve"])
    if undecided:
        warnings.append(f"{undecided} run(s) reached the cap undecided: they are no shots of V50 and no point of the "
                        f"curve's fit (raise numerics.max_time)")
    if failed:
        first = failed[0]
        warnings.append(f"{len(failed)} run(s) stopped by a guard are no shots of V50 and no point of the curve "
                        f"(failed_runs), e.g. {first['nose']} {first['impact_velocity']:g} m/s: {first['error']}")
        from .errors import DRIFTED

        drift = sorted({f["impact_velocity"] for f in failed if f["error"].startswith(DRIFTED)})
        if drift:  # not a numerical stop: whether a run drifts that far depends on how far it flies
            warnings.append(f"{len(drift)} speed(s) lost runs to the drift guard ({', '.join(f'{v:g}' for v in drift)} "
                            f"m/s): such a run flew far enough to reach the clamp's horizon, most often through or "
                            f"deep into the sheet, so dropping it can bias V50 and the curve; move projectile.axis_x "
                            f"towards -x or use a larger plate.span_diameter")
    if plan.members == 1:
        warnings.append("one run per speed on the preset's own lattice: near the limit the outcome flips with the "
                        "lattice's registration, and V50's interval, which takes every run as an independent shot, "
                        "leaves that scatter out; --ensemble N makes every point N shots on fresh lattices")
    base = plan.base
    warnings.append(f"V50, its interval and v_bl are this discretisation's (dx {base.effective_dx * 1e3:.3g} mm, horizon "
                    f"{base.horizon * 1e3:.3g} mm): the interval holds the shots' scatter, not the lattice's error, "
                    f"which near the limit is far larger than the residual velocity's u; a finer lattice's limit "
                    f"can lie outside it (docs/ballistics.md, 'The limit on finer lattices')")
    for nose, nd in out_noses.items():
        warnings += [f"{nose}: the residual-velocity fit's {c}" for c in nd["recht_ipson"].get("cautions", [])]
    if any("mirrored" in (p["petals_counted_on"] or "") for nd in out_noses.values() for p in nd["curve"]):
        warnings.append("petals are counted on the model that ran: a mirrored (half or quarter) model shows only "
                        "patterns symmetric about its planes (failure.petals_counted_on); ensemble members run "
                        "the full plate")
    return {"preset": plan.base.preset, "noses": out_noses, "speeds": plan.speeds, "members_per_point": plan.members,
            "runs": runs, "run_cap": MAX_SWEEP_MEMBERS, "refinement_budget_left": budget_left,
            "refinement_stopped": stopped, "speed_limit": plan.limit, "wall_time_s": wall_time_s,
            "failed_runs": failed,
            "warnings": warnings, "units": {"speed": "m/s", "energy": "J", "mass": "kg", "length": "m"}}


def _nose(plan: Plan, nose: str, summaries: dict[tuple[str, float], list[dict]]) -> dict[str, Any]:
    pts = [point(plan, n, v, s) for (n, v), s in summaries.items() if n == nose and s]  # s empty: every run failed
    return analyse(nose, pts, plan.base.projectile.mass, plan.link)


def nose_document(plan: Plan, nose: str, summaries: dict[tuple[str, float], list[dict]]) -> dict[str, Any]:
    """A nose's document (curve, ballistic limit, fit, energy) from run summaries keyed by (nose,
    speed in m/s), for callers that run the members themselves (pdimpact validate's run store)."""
    return _nose(plan, nose, summaries)


# --- files -----------------------------------------------------------------------------------

CSV_FIELDS = ("nose", "impact_velocity", "members", "perforated_members", "perforation_probability",
              "perforation_low", "perforation_high", "outcome", "decided", "residual_velocity",
              "residual_velocity_uncertainty", "fit_residual_velocity", "energy_absorbed",
              "energy_absorbed_uncertainty", "failure_mode", "plug_mass", "petals", "hole_diameter")


def curve_rows(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """The CSV's rows: one per nose and speed (units in docs/ballistics.md)."""
    rows = []
    for nose, nd in doc["noses"].items():
        ri = nd["recht_ipson"]
        for p in nd["curve"]:
            fit = (float(B.lambert_jonas(p["impact_velocity"], ri["a"], ri["p"], ri["v_bl"]))
                   if ri.get("fitted") else None)
            rows.append({"nose": nose, "impact_velocity": p["impact_velocity"], "members": p["members"],
                         "perforated_members": p["perforated_members"],
                         "perforation_probability": p["perforation_probability"],
                         "perforation_low": p["perforation_interval"][0], "perforation_high": p["perforation_interval"][1],
                         "outcome": p["outcome"], "decided": p["decided"], "residual_velocity": p["residual_velocity"],
                         "residual_velocity_uncertainty": p["residual_velocity_uncertainty"],
                         "fit_residual_velocity": fit, "energy_absorbed": p["energy_absorbed"],
                         "energy_absorbed_uncertainty": p["energy_absorbed_uncertainty"],
                         "failure_mode": p["failure_mode"], "plug_mass": p["plug_mass"], "petals": p["petals"],
                         "hole_diameter": p["hole_diameter"]})
    return rows


def csv_text(doc: dict[str, Any]) -> str:
    """The curve as CSV text: CSV_FIELDS, then curve_rows (empty cells for None)."""
    import csv
    import io

    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=list(CSV_FIELDS))
    w.writeheader()
    for row in curve_rows(doc):
        w.writerow({k: "" if v is None else v for k, v in row.items()})
    return buf.getvalue()


def write_csv(doc: dict[str, Any], path: str) -> None:
    with open(path, "w", newline="") as f:
        f.write(csv_text(doc))


FIGURE_FORMATS = ("png", "svg")


def write_png(doc: dict[str, Any], path: str) -> None:
    """The ballistic curve (curve_figure) as a PNG file."""
    with open(path, "wb") as f:
        f.write(curve_figure(doc, "png"))


def curve_figure(doc: dict[str, Any], fmt: str = "png") -> bytes:
    """The ballistic curve: residual velocity against impact speed with error bars per nose, the
    fit, V50 and its band; the probability of perforation (with its interval) on a second axis.
    fmt: png or svg. matplotlib's object API (no pyplot: safe in threads); a nose without a
    finished point (a sweep still running) is left out."""
    import io

    import matplotlib
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if fmt not in FIGURE_FORMATS:
        raise ValueError(f"figure format {fmt!r} (allowed: {', '.join(FIGURE_FORMATS)})")
    fig = Figure(figsize=(8, 5), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax2 = ax.twinx()
    colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    for c, (nose, nd) in zip(colours, doc["noses"].items()):
        pts = nd["curve"]
        if not pts:
            continue
        v = np.array([p["impact_velocity"] for p in pts])
        vr = np.array([p["residual_velocity"] for p in pts])
        u = np.array([p["residual_velocity_uncertainty"] or 0.0 for p in pts])
        ax.errorbar(v, vr, yerr=u, fmt="o", color=c, capsize=3, label=f"{nose}: v_r")
        ri = nd["recht_ipson"]
        if ri.get("fitted"):
            xs = np.linspace(min(ri["v_bl"], v.min()), v.max(), 200)
            ax.plot(xs, B.lambert_jonas(xs, ri["a"], ri["p"], ri["v_bl"]), "-", color=c,
                    label=f"{nose}: fit a={ri['a']:.3f}, p={ri['p']:.2f}, v_bl={ri['v_bl']:.1f} m/s")
        lim = nd["ballistic_limit"]
        if lim["v50"] is not None:
            lo, hi = lim["interval"]
            ax.axvline(lim["v50"], color=c, ls="--", lw=1)
            ax.axvspan(lo if lo is not None else v.min(), hi if hi is not None else v.max(), color=c, alpha=0.12,
                       label=f"{nose}: V50 {lim['v50']:.1f} m/s ({lim['method'].split(',')[0]})")
        prob = np.array([math.nan if p["perforation_probability"] is None else p["perforation_probability"] for p in pts])
        plo = np.array([p["perforation_interval"][0] for p in pts])
        phi = np.array([p["perforation_interval"][1] for p in pts])
        ax2.errorbar(v, prob, yerr=[prob - plo, phi - prob], fmt="s", mfc="none", color=c, alpha=0.35, capsize=2,
                     elinewidth=0.6)
        if lim["v50"] is not None and lim["spread"]:  # the fitted law of perforation
            xs = np.linspace(v.min(), v.max(), 300)
            z = (xs - lim["v50"]) / lim["spread"]
            pz = 0.5 * (1 + np.vectorize(math.erf)(z / math.sqrt(2))) if lim["fit"] == "probit" else 1 / (1 + np.exp(-z))
            ax2.plot(xs, pz, ":", color=c, lw=1.2)
    ax.set_xlabel("impact velocity v_i (m/s)")
    ax.set_ylabel("residual velocity v_r (m/s)")
    ax2.set_ylabel("probability of perforation (squares: 95 % interval; dotted: the fit)")
    ax2.set_ylim(-0.05, 1.05)
    ax.set_ylim(bottom=0)
    ax.set_title(f"ballistic curve, preset {doc['preset']}, {doc['members_per_point']} run(s) per point")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt)
    return buf.getvalue()
