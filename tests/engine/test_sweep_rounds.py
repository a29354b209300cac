"""engine.sweep.next_speeds, the refinement's next round that `pdimpact sweep --refine-limit` and the
service's refining sweeps both ask, on synthetic shots (no simulation): what it adds, why it stops,
and that run_sweep's loop over it adds the same speeds as the loop it replaced."""
from __future__ import annotations

import math

import pytest

from engine import preset
from engine.sweep import (
    BUDGET_SPENT,
    CAPPED,
    GUARDED,
    NO_BRACKET,
    NO_SPEED_LEFT,
    WITHIN_TOLERANCE,
    Plan,
    _nose,
    _width,
    next_speeds,
    propose,
    record_round,
    speed_limit,
    tolerance_met,
)

LIMITS = {"hemispherical": 47.3, "blunt": 61.8}  # m/s: the synthetic plates' ballistic limits


def shot(nose: str, v: float) -> dict:
    """A run's summary as engine.result.Result.summary gives it (the keys engine.sweep.point reads):
    perforated above the nose's limit, then the Lambert-Jonas residual velocity with a = 1, p = 2."""
    through = v > LIMITS[nose]
    vr = math.sqrt(v**2 - LIMITS[nose] ** 2) if through else 0.0  # Lambert & Jonas (1976), a = 1, p = 2
    return {"nose": nose, "impact_velocity": v, "perforated": through, "decided": True,
            "outcome": "perforated" if through else "stopped", "residual_velocity": vr,
            "residual_velocity_uncertainty": 0.5 if through else None, "rebound_velocity": None,
            "failure": {"mode": "plug" if through else "none"}, "wall_time_s": 1.0, "warnings": []}


def plan_of(speeds, tolerance=2.0, budget=48, noses=("hemispherical", "blunt")) -> Plan:
    plan = Plan(base=preset("tiny"), noses=list(noses), speeds=list(speeds), refine=True, tolerance=tolerance,
                budget=budget)
    plan.limit = speed_limit(plan.base)
    return plan


def ran(plan: Plan, speeds_by_nose: dict[str, list[float]] | None = None, shots: int = 1) -> dict:
    out = {(n, v): [shot(n, v)] * shots for n in plan.noses for v in plan.speeds}
    for n, vs in (speeds_by_nose or {}).items():
        out.update({(n, v): [shot(n, v)] for v in vs})
    return out


def test_a_separated_bracket_is_bisected_nose_by_nose_within_the_budget():
    plan = plan_of([30.0, 150.0])
    assert next_speeds(plan, ran(plan), 48) == ({"hemispherical": [90.0], "blunt": [90.0]}, "")
    assert next_speeds(plan, ran(plan), 1) == ({"hemispherical": [90.0]}, "")  # one run left: the first nose's


@pytest.mark.parametrize("budget,tolerance,noses,speeds,shots,why", [
    (0, 2.0, ("hemispherical",), [30.0, 150.0], 1, BUDGET_SPENT),
    (48, 2.0, ("hemispherical",), [100.0, 150.0], 1, NO_BRACKET),  # every shot perforated: no bracket
])
def test_it_stops_and_says_why(budget, tolerance, noses, speeds, shots, why):
    plan = plan_of(speeds, tolerance, noses=noses)
    assert next_speeds(plan, ran(plan, shots=shots), budget) == ({}, why)



def test_searching_outside_looks_beyond_an_unbracketed_grid_where_a_sweep_stops():
    # pdimpact validate's rule: every shot perforated at 100 and 150 m/s, so half the slowest (50: still
    # through for the hemispherical nose, limit 47.3), then half of that, then bisection once bracketed
    plan = plan_of([100.0, 150.0], noses=("hemispherical", "blunt"))
    shots = ran(plan)
    assert next_speeds(plan, shots, 48) == ({}, NO_BRACKET)
    assert next_speeds(plan, shots, 48, search_outside=True) == ({"hemispherical": [50.0], "blunt": [50.0]}, "")
    shots.update({(n, 50.0): [shot(n, 50.0)] for n in plan.noses})  # blunt stops at 50 (limit 61.8)
    adds, _ = next_speeds(plan, shots, 48, search_outside=True)
    assert adds == {"hemispherical": [25.0], "blunt": [75.0]}, adds  # below for one, bisection for the other

def stop_at(nose: str, v: float) -> dict:
    """shot() at v, but stopped: a lattice whose limit lies above v."""
    return {**shot(nose, v), "perforated": False, "outcome": "stopped", "residual_velocity": 0.0,
            "residual_velocity_uncertainty": None, "failure": {"mode": "none"}}


def test_an_estimated_v50_within_the_tolerance_stops_the_refinement():
    # a stop at 50 m/s above a perforation at 40: overlap, so a spread is estimated; V50's interval
    # (13.4-141.4 m/s) is within 500 m/s
    plan = plan_of([20.0, 25.0, 30.0, 40.0, 50.0, 150.0, 160.0, 170.0], 500.0, noses=("blunt",))
    shots = {("blunt", v): [shot("blunt", v) if v != 50.0 else stop_at("blunt", v)] for v in plan.speeds}
    shots[("blunt", 40.0)] = [{**shot("blunt", 100.0), "impact_velocity": 40.0}]  # through at 40
    assert next_speeds(plan, shots, 48) == ({}, WITHIN_TOLERANCE)


def test_a_separated_bracket_never_meets_the_tolerance():
    # 4 stops at 40, 4 perforations at 40.2 m/s: the interval is the bracket, 0.2 m/s wide, because no
    # spread is estimated; bisecting to such a chance separation is no 95 % interval: refine on
    from engine.ballistics import v50_fit

    sep = v50_fit([40.0] * 4 + [40.2] * 4, [False] * 4 + [True] * 4)
    assert sep["interval"] == pytest.approx([40.0, 40.2], abs=1e-6) and _width(sep) <= 2.0
    assert not tolerance_met(sep, 2.0)
    # shots that overlap, as wide: an estimated spread, and the same width meets it
    est = v50_fit([39.0] * 40 + [41.0] * 40, [False] * 36 + [True] * 4 + [True] * 36 + [False] * 4)
    assert est["spread"] is not None and _width(est) <= 2.0 and tolerance_met(est, 2.0)


def test_a_single_shot_a_side_leaves_v50_open_and_the_refinement_goes_on():
    # one stop and one perforation bound nothing at 95 % (2 x 2 log 2 < 3.84): never 'within'
    plan = plan_of([30.0, 150.0], 500.0, noses=("hemispherical",))
    assert next_speeds(plan, ran(plan), 48) == ({"hemispherical": [90.0]}, "")


def test_a_speed_with_both_outcomes_is_bisected_on_both_sides():
    # 0 of 4 at 38, 3 of 4 at 40, 4 of 4 at 42: V50 sits at 40, already run; before, nothing was
    # proposed and the refinement stopped with its budget unspent
    limit = {"v50": 40.0, "interval": [38.5, 40.5], "method": "bracket (separated at 40 m/s): ..."}
    assert propose(limit, [38.0, 40.0, 42.0], 200.0) == [39.0, 41.0]
    # alone, or at the edge of the tested range: a step of STEP_OUT beyond it
    assert propose({**limit, "interval": [None, None]}, [40.0], 200.0) == [38.0, 42.0]
    assert propose(limit, [40.0, 42.0], 200.0) == [38.0, 41.0]
    assert NO_SPEED_LEFT != NO_BRACKET


def replaced_loop(plan: Plan, summaries: dict) -> tuple[list[tuple[str, float]], str]:
    """run_sweep's refinement loop as it was before next_speeds (commit 8ee2769), on synthetic shots."""
    budget, stopped, added = plan.budget, "", []
    while True:
        todo = []
        for nose in plan.noses:
            limit = _nose(plan, nose, summaries)["ballistic_limit"]
            if tolerance_met(limit, plan.tolerance):  # the rule both loops share
                continue
            tested = [v for (n, v) in summaries if n == nose]
            todo += [(nose, v) for v in propose(limit, tested, plan.limit)]
        if not todo:
            stopped = (WITHIN_TOLERANCE if all(tolerance_met(_nose(plan, n, summaries)["ballistic_limit"], plan.tolerance)
                                               for n in plan.noses) else NO_SPEED_LEFT)
            break
        fit = budget // plan.members
        if fit == 0:
            stopped = BUDGET_SPENT
            break
        todo = todo[:fit]
        budget -= len(todo) * plan.members
        summaries.update({(n, v): [shot(n, v)] for n, v in todo})
        added += todo
    return added, stopped


def new_loop(plan: Plan, summaries: dict) -> tuple[list[tuple[str, float]], str, dict]:
    """run_sweep's loop now: next_speeds, then record_round once the round ran."""
    budget, added, refinement = plan.budget, [], {n: [] for n in plan.noses}
    while True:
        todo, stopped = next_speeds(plan, summaries, budget)
        if not todo:
            return added, stopped, refinement
        pairs = [(n, v) for n, vs in todo.items() for v in vs]
        budget -= len(pairs) * plan.members
        summaries.update({(n, v): [shot(n, v)] for n, v in pairs})
        record_round(plan, summaries, todo, refinement)
        added += pairs


@pytest.mark.parametrize("budget,tolerance", [(7, 2.0), (48, 2.0), (48, 10.0), (3, 0.01)])
def test_run_sweeps_loop_adds_what_the_replaced_loop_added(budget, tolerance):
    plan = plan_of([30.0, 150.0], tolerance, budget)
    before, why_before = replaced_loop(plan, ran(plan))
    after, why_after, refinement = new_loop(plan, ran(plan))
    assert after == before and why_after == why_before and len(before) >= 2
    # each nose's record lists its added speeds in order, each inside the bracket it refined
    assert [(n, e["added"]) for n in plan.noses for e in refinement[n]] == sorted(before, key=lambda p: plan.noses.index(p[0]))
    assert all(30.0 < e["added"] < 150.0 for es in refinement.values() for e in es)


def test_an_undecided_point_is_not_called_stopped():
    # a run still moving at 12 m/s at the cap: its absorbed energy is what the sheet took so far
    from engine.sweep import point

    plan = plan_of([30.0])
    s = {**shot("hemispherical", 30.0), "decided": False, "outcome": "undecided", "residual_velocity": 12.0}
    pt = point(plan, "hemispherical", 30.0, [s])
    assert pt["energy_basis"].startswith("undecided") and pt["undecided_members"] == 1
    assert pt["residual_velocity"] == 12.0  # the bound the energy is from (it once showed 0 beside it)
    assert pt["energy_absorbed"] == pytest.approx(0.5 * plan.base.projectile.mass * (30.0**2 - 12.0**2), rel=1e-12)


def test_a_speed_whose_every_run_reached_the_cap_stops_that_noses_refinement():
    # on tiny at the standard lattice the refinement once spent 12 of its 16 runs at 31-32.5 m/s,
    # all undecided at the 1 ms cap: no shots, and bisecting towards them only adds more
    plan = plan_of([30.0, 150.0], noses=("hemispherical",))
    shots = ran(plan)
    capped = {**shot("hemispherical", 90.0), "decided": False, "perforated": False, "outcome": "undecided"}
    shots[("hemispherical", 90.0)] = [capped]
    assert next_speeds(plan, shots, 48) == ({}, CAPPED)
    # decided there, it is a shot: the bracket 90-150 is bisected on
    shots[("hemispherical", 90.0)] = [stop_at("hemispherical", 90.0)]
    assert next_speeds(plan, shots, 48) == ({"hemispherical": [120.0]}, "")
    # the other nose refines on while this one is stopped
    both = plan_of([30.0, 150.0])
    shots = ran(both)
    shots[("hemispherical", 90.0)] = [capped]
    assert next_speeds(both, shots, 48) == ({"blunt": [90.0]}, "")


def test_a_shotless_speed_outside_the_bracket_does_not_stop_the_refinement():
    # a run undecided at 1.05 m/s (far below the 30-150 m/s bracket) once stopped the nose as CAPPED,
    # although bisecting 30-150 never goes near it
    plan = plan_of([30.0, 150.0], noses=("hemispherical",))
    shots = ran(plan)
    shots[("hemispherical", 1.05)] = [{**shot("hemispherical", 1.05), "decided": False, "outcome": "undecided"}]
    assert next_speeds(plan, shots, 48) == ({"hemispherical": [90.0]}, "")
    del shots[("hemispherical", 1.05)]
    shots[("hemispherical", 200.0)] = []  # a guard stopped every run there: above the bracket too
    assert next_speeds(plan, shots, 48) == ({"hemispherical": [90.0]}, "")


def test_a_speed_inside_the_bracket_whose_every_run_a_guard_stopped_stops_that_noses_refinement():
    # refinement once spent 4 of 6 runs on speeds the energy guard stopped, V50 unchanged
    plan = plan_of([30.0, 150.0])
    shots = ran(plan)
    shots[("hemispherical", 90.0)] = []  # tested, no run left: every one stopped by a guard
    assert next_speeds(plan, shots, 48) == ({"blunt": [90.0]}, "")  # the other nose refines on
    one = plan_of([30.0, 150.0], noses=("hemispherical",))
    assert next_speeds(one, {k: v for k, v in shots.items() if k[0] == "hemispherical"}, 48) == ({}, GUARDED)
    # every run of the sweep stopped: no shots at all, and the reason is the guard, not the grid
    assert next_speeds(one, {("hemispherical", 30.0): [], ("hemispherical", 150.0): []}, 48) == ({}, GUARDED)
