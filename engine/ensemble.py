"""Ensembles: the same impact at N registrations of the projectile's axis on the lattice.

A regular lattice has symmetries a real sheet does not: a centred axis sits between four point
columns, mirror planes run through it, and a slender nose threads between columns. Members shift
the lattice under the impact axis (numerics.registration, at most dx/sqrt(2), far below any length
of the physics: the projectile's radius is 26 lattice spacings on the standard plate), so their
spread measures how much the answer owes to the registration. Members run on the full plate.

`aggregate` works on member summaries (plain dicts), so that the CLI and the service, which holds
members as jobs of their own, report an ensemble the same way.
"""
from __future__ import annotations

import math
import re
from collections.abc import Callable

from .failure import aggregate_failure
from .scene import Scene, with_overrides
from .uncertainty import CALIBRATED_DROP_FRACTION, RUN_ONE, UNCHECKED, calibration, domain_differences, undecided_method

MAX_MEMBERS = 64
_PLASTIC = 1.32471795724474602596  # plastic number: the R2 sequence (Roberts 2018)


def member_registrations(members: int, start: int = 0) -> list:
    """Lattice registrations (x, y) of the members, in lattice spacings: terms start+1 .. start+members
    of the R2 low-discrepancy sequence over [0, 1/2)^2 (the lattice is mirror-symmetric about its
    cell edges and column centres, so that square holds every registration of the axis)."""
    a1, a2 = 1.0 / _PLASTIC, 1.0 / _PLASTIC**2
    return [(0.5 * ((0.5 + a1 * (k + 1)) % 1.0), 0.5 * ((0.5 + a2 * (k + 1)) % 1.0))
            for k in range(start, start + members)]


def member_offsets(members: int, dx: float) -> list:
    """The members' registrations as offsets of the axis from the symmetric position, m."""
    return [(rx * dx, ry * dx) for rx, ry in member_registrations(members)]


def member_scenes(scene: Scene, members: int, start: int = 0) -> list:
    """The members' scenes: the base scene on the lattice registrations of member_registrations
    (full model; the base scene's own registration is replaced)."""
    if not 2 <= members <= MAX_MEMBERS:
        raise ValueError(f"ensemble: {members} members (allowed: 2 to {MAX_MEMBERS})")
    # a member's lattice has no mirror plane under the axis: auto runs it on the full plate
    sym = {"symmetry": "auto"} if scene.numerics.symmetry in ("half", "quarter") else {}
    return [with_overrides(scene, {"numerics": {"registration": reg, **sym}})
            for reg in member_registrations(members, start)]


def _mean(xs: list) -> float:
    return sum(xs) / len(xs)


def _std(xs: list) -> float:
    """Sample standard deviation (n - 1), m/s."""
    if len(xs) < 2:
        return 0.0
    m = _mean(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))


CONFIDENCE = 0.95  # of the perforation probability's interval
# Agreeing members that check a stopped outcome where one run cannot (uncertainty.closeness_unchecked):
# with 4 agreeing stops the perforation probability's 95 % interval reaches 0.60, with 2 already 0.84.
CHECKING_MEMBERS = 4


def _binomial_tail(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p)."""
    return sum(math.comb(n, j) * p**j * (1.0 - p) ** (n - j) for j in range(k, n + 1))


def _solve(f, target: float) -> float:
    """p in [0, 1] with f(p) = target for f increasing in p, by bisection to the last bit."""
    lo, hi = 0.0, 1.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


def binomial_interval(k: int, n: int, level: float = CONFIDENCE) -> tuple[float, float]:
    """Clopper-Pearson interval of a probability from k successes in n trials (Clopper & Pearson 1934):
    the p at which P(X >= k) and P(X <= k) are each (1 - level)/2; exact, never narrower than the
    level asks, still an interval at k = 0 or k = n. Solved on the binomial sums (n <= MAX_MEMBERS),
    so the web process needs no statistics library."""
    a = 0.5 * (1.0 - level)
    lo = 0.0 if k == 0 else _solve(lambda p: _binomial_tail(k, n, p), a)
    hi = 1.0 if k == n else _solve(lambda p: _binomial_tail(k + 1, n, p), 1.0 - a)  # P(X <= k) = a
    return lo, hi


def shot_tally(summaries: list) -> tuple[int, int, tuple[float, float]]:
    """(perforated, decided) members of a set of runs and the perforation probability's interval
    over the decided ones: a run undecided at the cap has no outcome yet, so it is no shot ([0, 1]
    where none is decided). What an ensemble and a sweep's point both count."""
    k = sum(1 for s in summaries if s["perforated"])
    shots = sum(1 for s in summaries if s["decided"])
    return k, shots, (binomial_interval(k, shots) if shots else (0.0, 1.0))


def _residual_uncertainty(scene: Scene, v0: float, perf: list, n: int) -> tuple[float | None, str]:
    """u of the mean residual velocity of the perforated members, and how it was obtained."""
    k = len(perf)
    if k == 0:
        return 0.0, f"none needed: no member of {n} perforated, the residual velocity is 0 by definition"
    mean, std = _mean(perf), _std(perf)
    cal = calibration(scene)
    if cal is None:
        spread = (f"the {k} perforated members' mean has a spread of {std / math.sqrt(k):.3g} m/s (std/sqrt(k)), "
                  f"which leaves that error out") if k >= 2 else "one member perforated: no spread to measure"
        return None, f"none: the discretisation is not calibrated (docs/accuracy.md), so its error is unknown; {spread}"
    if k == 1:  # no spread to measure: the single-run figure
        u = cal.of(v0 - mean)
        how = f"1 of {n} members perforated: its single-run calibration ({cal.source})"
    else:
        # the registration mean's own error plus the spread of the mean (GUM: independent terms in quadrature)
        u = math.sqrt(cal.ensemble_bias() ** 2 + std**2 / k)
        bias = ("the bias of the registration mean" if cal.bias is not None else
                "the single-run u as the bias (the registration mean's was not measured)")
        how = f"ensemble of {k} perforated members: sqrt(bias^2 + std^2/{k}) with {bias} ({cal.source})"
    if domain_differences(scene, v0 - mean, cal):
        how += "; outside the calibration's domain: extrapolated"
    return u, how

# a figure in a warning's text: a number standing alone (a minus sign may lead it); digits joined to
# a word, or to another number by "-" or "," (a range "4.8%-14.5%", "1,234", a hash), are text
_NUMBER = re.compile(r"(?<![\w%.,-])-?\d+(?:\.\d+)?(?:[eE][+-]?\d+)?(?![\w.]|[-,]\d)")


def merge_member_warnings(member_warnings: list, n: int) -> list:
    """The members' warnings once each: those that differ only in their figures become one text whose
    figures are the members' range ("44 to 53%"), with "(k of n members)" after it, k the members
    that gave it; a single run's came-close advice is reworded for an ensemble, which is what it asks for."""
    groups: dict = {}
    for member, ws in enumerate(member_warnings):
        for w in ws:
            texts, who = groups.setdefault(_NUMBER.sub("{}", w.replace("{", "{{").replace("}", "}}")), ([], set()))
            texts.append(w)
            who.add(member)
    out = []
    for template, (texts, who) in groups.items():
        k = len(who)
        slots = []
        for column in zip(*(_NUMBER.findall(t) for t in texts)):
            lo, hi = min(column, key=float), max(column, key=float)
            slots.append(lo if float(lo) == float(hi) else f"{lo} to {hi}")
        text = template.format(*slots)
        if text.startswith(RUN_ONE):
            who_text = "a member's outcome is" if k == 1 else f"{k} of {n} members' outcomes are"
            text = f"{who_text} uncertain: {text[len(RUN_ONE):]}"
        elif n > 1:
            text += f" ({k} of {n} members)"
        out.append(text)
    return sorted(out)


def aggregate(scene: Scene, summaries: list) -> dict:
    """One summary for the ensemble of `scene` from its members' summaries. Every decided member is
    a shot: the perforation probability is perforated / decided members with its binomial interval
    (a member undecided at the cap has no outcome yet), the residual velocity the mean of the
    perforated members only (a member that stopped has no residual velocity to average in), the
    outcome `mixed` where decided members disagree. While any member is undecided the outcome is
    `undecided` (unless the decided ones already disagree) and the residual velocity an upper bound:
    the largest of the perforated members' and the undecided members' speeds at the cap (an
    undecided member either stops, or perforates no faster than it moves at the cap); the
    `ensemble` statistics stay those of the perforated members."""
    n = len(summaries)
    v = [s["residual_velocity"] for s in summaries]
    # an undecided member has no outcome yet: it neither agrees nor disagrees
    outcomes = sorted({s["outcome"] for s in summaries if s["decided"]}) or ["undecided"]
    decided = all(s["decided"] for s in summaries)
    perf = [s["residual_velocity"] for s in summaries if s["perforated"]]
    k, shots, (lo, hi) = shot_tally(summaries)
    at_cap = [abs(s["residual_velocity"]) for s in summaries if not s["decided"]]
    mean = _mean(perf) if decided and perf else max(perf + at_cap, default=0.0)
    v0 = scene.projectile.impact_velocity
    if not decided:
        u, method = None, undecided_method(f"{sum(not s['decided'] for s in summaries)} of {n} members")
    else:
        u, method = _residual_uncertainty(scene, v0, perf, n)
    first = [s["first_contact_time"] for s in summaries if s["first_contact_time"] is not None]
    last = [s["last_contact_time"] for s in summaries if s["last_contact_time"] is not None]
    # a member's "not checked" is what an ensemble of CHECKING_MEMBERS or more decided members checks: its shots
    checks = shots >= CHECKING_MEMBERS
    warnings = merge_member_warnings([[w for w in s["warnings"] if not (checks and w.startswith(UNCHECKED))]
                                      for s in summaries], n)
    close = sum(s.get("outcome_confidence") == "low" for s in summaries)  # stopped close, or perforated near the limit
    mixed = len(outcomes) > 1
    undecided_note = f", {n - shots} undecided at the cap" if shots < n else ""
    odds = (f"the perforation probability is {k / shots:.2f}, {CONFIDENCE:.0%} interval {lo:.2f}-{hi:.2f}"
            if shots else "no member is decided: no perforation probability")
    bound = "the residual velocity is an upper bound (the undecided members' speeds at the cap)"
    if mixed:
        counts = (f"{k} of {shots} decided members perforated{undecided_note}, probability {k / shots:.2f}, "
                  f"{CONFIDENCE:.0%} interval {lo:.2f}-{hi:.2f}")
        residual = "the residual velocity is the mean of the perforated members" if decided else bound
        warnings.append(f"members disagree on the outcome ({', '.join(outcomes)}: {counts}): near the ballistic "
                        f"limit; {residual}")
    elif not decided:
        agree = (f"the {shots} decided {'member' if shots == 1 else 'members'} {outcomes[0]}: {odds}" if shots
                 else odds)
        warnings.append(f"{n - shots} of {n} members reached the cap undecided, so the ensemble's outcome is open "
                        f"({agree}); {bound}: raise numerics.max_time")
    elif close and k == n:
        warnings.append(f"all {n} members perforated but {close} lost over {CALIBRATED_DROP_FRACTION:.0%} of the "
                        f"speed, near the ballistic limit: {odds}; the residual velocity depends strongly on the lattice there")
    elif close:
        warnings.append(f"all {n} members {outcomes[0]} but {close} came close: {odds}; more members narrow it")
    unchecked = any(s.get("outcome_confidence") == "unchecked" for s in summaries)
    rebounds = [s.get("rebound_velocity") for s in summaries if s.get("rebound_velocity") is not None]
    wall = sum(s["wall_time_s"] for s in summaries)
    head = summaries[0]
    return {
        "nose": scene.projectile.nose, "impact_velocity": v0,
        "residual_velocity": mean, "residual_velocity_uncertainty": u, "uncertainty_method": method,
        "velocity_drop": v0 - mean, "perforated": k == n,
        "rebound_velocity": _mean(rebounds) if rebounds and k == 0 else None,
        "outcome": "mixed" if mixed else outcomes[0] if decided else "undecided", "decided": decided,
        "outcome_confidence": "none" if not decided else "low" if mixed or close else
        "unchecked" if unchecked and not checks else "high",
        "footprint_damage": max(s.get("footprint_damage", 0.0) for s in summaries),
        "failure": aggregate_failure(summaries),
        "decided_time": max((s["decided_time"] for s in summaries if s["decided_time"] is not None), default=None),
        "first_contact_time": min(first, default=None), "last_contact_time": max(last, default=None),
        "n_points": head["n_points"], "n_bonds": head["n_bonds"],
        "n_steps": sum(s["n_steps"] for s in summaries), "dt": head["dt"],
        "simulated_time": max(s["simulated_time"] for s in summaries), "wall_time_s": wall,
        "bond_updates_per_s": sum(s["n_bonds"] * s["n_steps"] for s in summaries) / max(wall, 1e-12),
        "energy_balance_error": max(s["energy_balance_error"] for s in summaries),
        "energy_balance_error_max": max(s["energy_balance_error_max"] for s in summaries),
        "max_damage": max(s["max_damage"] for s in summaries),
        "preset": scene.preset, "dx": scene.effective_dx, "discretisation": head["discretisation"],
        "warnings": warnings, "engine_version": head["engine_version"], "scene_hash": scene.scene_hash(),
        "ensemble": {"members": n, "residual_velocity": v, "outcomes": [s["outcome"] for s in summaries],
                     "perforated_members": k, "decided_members": shots,
                     "perforation_probability": k / shots if shots else None,
                     "perforation_interval": [lo, hi], "perforation_interval_level": CONFIDENCE,
                     # statistics of the perforated members' residual velocities, m/s: None where they
                     # are not defined (no perforated member; a spread needs two)
                     "mean": _mean(perf) if k else None, "std": _std(perf) if k >= 2 else None,
                     "min": min(perf) if k else None, "max": max(perf) if k else None,
                     "std_of_mean": _std(perf) / math.sqrt(k) if k >= 2 else None,
                     "rebound_velocity": [s.get("rebound_velocity") for s in summaries],
                     "registrations": [list(s2.numerics.registration) for s2 in member_scenes(scene, n)],
                     "member_scene_hashes": [s["scene_hash"] for s in summaries]},
    }


def simulate_ensemble(scene: Scene, members: int, progress: Callable[[float, float], None] | None = None,
                      should_stop: Callable[[], bool] | None = None) -> tuple[dict, list]:
    """Run the members one after the other (each with all threads); returns (summary, results)."""
    from .solver.timeloop import simulate

    scenes = member_scenes(scene, members)
    results = []
    for k, sc in enumerate(scenes):
        sub = None if progress is None else (lambda f, t, k=k: progress((k + f) / members, t))
        results.append(simulate(sc, progress=sub, should_stop=should_stop))
    return aggregate(scene, [r.summary() for r in results]), results
