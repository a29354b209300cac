"""POST /sweeps and its routes on the tiny plate (real SQLite, real worker processes): the sweep is one
record over member jobs; its curve is engine.sweep's from the members' summaries; CSV, PNG and SVG;
cancel and delete cascade to the members; the queue cap and bad input are 422 naming the field."""
from __future__ import annotations

import csv
import io
import json

import pytest
from fastapi.testclient import TestClient
from svc_helpers import JOB_S, WRITE_HEADERS, assert_problem, make_settings, wait_until, wait_workers

from engine import preset
from engine.sweep import BUDGET_SPENT, CSV_FIELDS, Plan, document, run_sweep
from service.http.app import create_app

NOSES = ["hemispherical", "blunt"]
SPEEDS = [30.0, 150.0]  # tiny: 30 m/s stops both noses, 150 m/s goes through (tests/engine/test_sweep.py)


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    """TestClient over the app with two real worker processes."""
    data = tmp_path_factory.mktemp("sweeps") / "data"
    with TestClient(create_app(make_settings(data, workers=2)), raise_server_exceptions=False,
                    headers=WRITE_HEADERS) as client:
        wait_workers(client)
        yield client


def post(client, body: dict, status: int = 202):
    r = client.post("/sweeps", json=body)
    assert r.status_code == status, r.text
    return r


def test_a_sweep_runs_its_members_as_jobs_and_serves_the_curve(two):
    r = post(two, {"noses": NOSES, "velocities": "30,150", "preset": "tiny", "label": "sweep test"})
    sweep = r.json()
    sid = sweep["id"]
    assert r.headers["location"] == f"/sweeps/{sid}" and sweep["status"] in ("queued", "running")
    assert sweep["members"] == 4 and sweep["points"] == 4 and sweep["plan"]["speeds"] == SPEEDS
    assert [(p["nose"], p["impact_velocity"]) for p in sweep["point_jobs"]] == [(n, v) for n in NOSES for v in SPEEDS]
    assert set(sweep["noses"]) == set(NOSES) and sweep["final"] is False and sweep["label"] == "sweep test"
    assert sweep["points_done"] == 0 and all(nd["curve"] == [] for nd in sweep["noses"].values())  # nothing ran yet
    members = [j for p in sweep["point_jobs"] for j in p["jobs"]]
    assert sweep["links"]["members"] == [f"/jobs/{m}" for m in members]
    seen = []

    def finished():
        s = two.get(f"/sweeps/{sid}").json()
        seen.append((s["progress"], s["points_done"], sum(len(nd["curve"]) for nd in s["noses"].values())))
        return s if s["status"] in ("succeeded", "failed", "cancelled") else None
    done = wait_until(finished, 2 * JOB_S, f"sweep {sid} to end", interval=0.5)
    assert done["status"] == "succeeded", done["error"]
    # the curve grew with the points done, never ahead of them
    assert all(n == k for _, k, n in seen) and [k for _, k, _ in seen] == sorted(k for _, k, _ in seen)
    assert done["final"] and done["points_done"] == 4 and done["progress"] == 1.0
    assert done["members_by_status"]["succeeded"] == 4
    # the members are ordinary jobs; the sweep's curve is engine.sweep's from their summaries
    summaries: dict = {}
    for p in done["point_jobs"]:
        results = [two.get(f"/jobs/{j}").json()["result"] for j in p["jobs"]]
        summaries[(p["nose"], p["impact_velocity"])] = results
    plan = Plan(base=preset("tiny", nose=NOSES[0], impact_velocity=SPEEDS[-1]), noses=NOSES, speeds=SPEEDS)
    expected = json.loads(json.dumps(document(plan, summaries, 4, 0.0)))
    assert done["noses"] == expected["noses"] and done["warnings"] == expected["warnings"]
    for nose in NOSES:
        nd = done["noses"][nose]
        assert [pt["impact_velocity"] for pt in nd["curve"]] == SPEEDS
        assert nd["curve"][0]["perforated_members"] == 0 and nd["curve"][1]["perforated_members"] == 1
        lim = nd["ballistic_limit"]
        assert lim["bracket"]["highest_without_perforation"] == 30.0 and lim["bracket"]["lowest_all_perforated"] == 150.0
        assert {"v50", "interval", "fit"} <= set(lim) and {"fitted", "points"} <= set(nd["recht_ipson"])
        assert [e["impact_velocity"] for e in nd["energy_absorbed"]] == SPEEDS
    # the stored aggregate is what GET served
    assert two.app.state.store.get(sid)["result"]["noses"] == done["noses"]
    # CSV: engine.sweep's columns, a row per nose and speed
    c = two.get(f"/sweeps/{sid}/curve.csv")
    assert c.status_code == 200 and c.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(c.text)))
    assert c.text.splitlines()[0].split(",") == list(CSV_FIELDS)
    assert [(row["nose"], float(row["impact_velocity"])) for row in rows] == [(n, v) for n in NOSES for v in SPEEDS]
    png = two.get(f"/sweeps/{sid}/curve.png")
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n" and png.headers["content-type"] == "image/png"
    svg = two.get(f"/sweeps/{sid}/curve.svg")
    assert svg.status_code == 200 and svg.headers["content-type"].startswith("image/svg+xml") and b"<svg" in svg.content[:600]
    assert two.get(f"/sweeps/{sid}/curve.png").content == png.content  # kept once rendered
    # one record: listed under /sweeps, not under /jobs (nor its members); /jobs/{id} points to it
    assert sid in [s["id"] for s in two.get("/sweeps").json()["sweeps"]]
    listed = [j["id"] for j in two.get("/jobs?limit=500").json()["jobs"]]
    assert sid not in listed and not set(members) & set(listed)
    assert assert_problem(two.get(f"/jobs/{sid}"), 404)["links"]["sweep"] == f"/sweeps/{sid}"
    # a member goes only with its sweep
    p = assert_problem(two.delete(f"/jobs/{members[0]}"), 409)
    assert p["links"]["group"] == f"/sweeps/{sid}"
    assert assert_problem(two.post(f"/sweeps/{sid}/cancel"), 409)["type"].endswith("sweep-finished")
    # the same sweep again: every member a cache hit, succeeded at once
    again = post(two, {"noses": NOSES, "velocities": [150, 30], "preset": "tiny"}).json()
    assert again["status"] == "succeeded" and again["noses"] == done["noses"]
    assert two.delete(f"/sweeps/{sid}").status_code == 204
    assert_problem(two.get(f"/sweeps/{sid}"), 404)
    assert all(two.get(f"/jobs/{m}").status_code == 404 for m in members)
    assert two.get(f"/jobs/{again['point_jobs'][0]['jobs'][0]}").status_code == 200  # the other sweep's stay


def test_cancel_cascades_to_members_and_delete_waits_for_it(bare):
    sweep = post(bare, {"noses": ["conical"], "velocities": "40:60:10", "preset": "tiny", "ensemble": 2}).json()
    sid, members = sweep["id"], [f"/jobs/{j}" for p in sweep["point_jobs"] for j in p["jobs"]]
    assert sweep["members"] == 6 and sweep["members_per_point"] == 2 and sweep["status"] == "queued"
    p = assert_problem(bare.delete(f"/sweeps/{sid}"), 409)  # as an ensemble: cancel it first
    assert p["type"].endswith("sweep-active")
    r = bare.post(f"/sweeps/{sid}/cancel")
    assert r.status_code == 200, r.text
    assert r.json()["status"] == "cancelled" and r.json()["members_by_status"]["cancelled"] == 6
    assert all(bare.get(m).json()["status"] == "cancelled" for m in members)
    assert bare.get(f"/sweeps/{sid}/curve.csv").text.splitlines() == [",".join(CSV_FIELDS)]  # no point done
    assert bare.get(f"/sweeps/{sid}/curve.png").content[:4] == b"\x89PNG"
    assert bare.delete(f"/sweeps/{sid}").status_code == 204
    assert all(bare.get(m).status_code == 404 for m in members)


def test_a_sweep_larger_than_a_queue_cap_is_422_naming_the_cap(bare):
    # 21 runs: over the per-client cap of 20 queued jobs (the tests' default settings)
    p = assert_problem(bare.post("/sweeps", json={"noses": ["blunt"], "velocities": "30:130:5", "preset": "tiny"}), 422)
    assert p["type"].endswith("over-queue-cap") and "cap of 20 queued jobs" in p["detail"]
    assert p["errors"][0]["field"] == "velocities" and p["errors"][0]["allowed"] == {"le": 20}
    assert not bare.get("/sweeps").json()["sweeps"] or all(
        s["plan"]["speeds"][0] != 30.0 or len(s["plan"]["speeds"]) != 21 for s in bare.get("/sweeps").json()["sweeps"])


@pytest.mark.parametrize("change,field,needle", [
    ({"velocities": "60:30:10"}, "velocities", "empty range"),
    ({"velocities": "fast"}, "velocities", "not a number"),
    ({"velocities": [0]}, "velocities", "allowed range 0.5 <= v <="),  # tiny: dx 0.5 mm over a 1 ms cap
    ({"velocities": [0.3, 30]}, "velocities", "0.3 m/s is outside the allowed range 0.5 <= v <="),
    ({"velocities": [30, 5000]}, "velocities", "allowed range 0.5 <= v <="),
    ({"velocities": []}, "velocities", "1 to 2000 speeds"),
    ({"velocities": ["30"]}, "velocities", "a list of numbers"),
    ({"noses": ["ogive"]}, "noses.0", "hemispherical"),
    ({"noses": ["blunt", "blunt"]}, "noses", "each nose once"),
    ({"noses": []}, "noses", "at least 1"),
    ({"ensemble": 65}, "ensemble", "64"),
    ({"refine_limit": True, "tolerance": 0}, "tolerance", "greater than 0"),
    ({"refine_limit": True, "tolerance": -2.0}, "tolerance", "greater than 0"),
    ({"refine_limit": True, "budget": 0}, "budget", "greater than or equal to 1"),
    ({"refine_limit": True, "budget": 2001}, "budget", "less than or equal to 2000"),
    ({"refine_limit": True, "budget": "4"}, "budget", "integer"),
    ({"refine_limit": True, "budget": 1, "ensemble": 2}, "budget", "at least 2"),
    ({"tolerance": 1.0}, "tolerance", "only with refine_limit"),
    ({"budget": 4}, "budget", "only with refine_limit"),
    ({"projectile": {"nose": "blunt"}}, "projectile.nose", "leave it out"),
    ({"plate": {"thickness": "2e-3"}}, "plate.thickness", ""),
    ({"velocity": [30]}, "velocity", ""),
])
def test_bad_sweeps_are_422_naming_the_field(bare, change, field, needle):
    body = {"noses": ["blunt"], "velocities": [30, 60], "preset": "tiny", **change}
    p = assert_problem(bare.post("/sweeps", json=body), 422)
    assert any(e["field"] == field for e in p["errors"]), p
    assert needle in p["detail"], p
    if field in ("tolerance", "budget") and "only with" not in needle:  # the whole allowed range, units in the schema
        e = next(e for e in p["errors"] if e["field"] == field)
        assert e["allowed"] == ({"gt": 0, "le": 1500.0} if field == "tolerance" else
                                {"ge": 2 if "ensemble" in change else 1, "le": 2000}), e
    if change.get("velocities") == [30, 5000]:
        e = next(e for e in p["errors"] if e["field"] == "velocities")
        assert e["allowed"]["ge"] == pytest.approx(0.5) and 30 < e["allowed"]["le"] < 5000


def test_an_unknown_sweep_is_404(bare):
    assert_problem(bare.get("/sweeps/0123456789abcdef0123456789abcdef"), 404)
    assert_problem(bare.get("/sweeps/nope/curve.png"), 404)


def test_cancel_stops_running_members_too(two):
    # long members (svc_helpers.long_job's numerics: several seconds each): two run, one waits
    body = {"noses": ["conical"], "velocities": [151, 152, 153], "preset": "tiny",
            "numerics": {"dt": 5e-9, "history_points": 1000}}
    sweep = post(two, body).json()
    sid, members = sweep["id"], [j for p in sweep["point_jobs"] for j in p["jobs"]]
    wait_until(lambda: two.get(f"/sweeps/{sid}").json()["members_by_status"]["running"] >= 1, JOB_S,
               "a member to run", interval=0.2)
    r = two.post(f"/sweeps/{sid}/cancel")
    assert r.status_code in (200, 202), r.text
    assert r.json()["cancel_requested"]
    done = wait_until(lambda: (s := two.get(f"/sweeps/{sid}").json())["status"] in ("cancelled", "succeeded", "failed")
                      and s, 60, "the sweep to end", interval=0.2)
    assert done["status"] == "cancelled", done
    statuses = [two.get(f"/jobs/{m}").json()["status"] for m in members]
    assert "cancelled" in statuses and set(statuses) <= {"cancelled", "succeeded"}
    assert two.app.state.store.get(sid)["status"] == "cancelled"  # stored once, by the last member's end
    assert two.delete(f"/sweeps/{sid}").status_code == 204


def test_an_ensemble_per_point_counts_every_member_as_a_shot(two):
    sweep = post(two, {"noses": ["conical"], "velocities": [150], "preset": "tiny", "ensemble": 2}).json()
    sid = sweep["id"]
    done = wait_until(lambda: (s := two.get(f"/sweeps/{sid}").json())["status"] in ("succeeded", "failed") and s,
                      2 * JOB_S, "the sweep to end", interval=0.5)
    assert done["status"] == "succeeded", done["error"]
    jobs = done["point_jobs"][0]["jobs"]
    summaries = [two.get(f"/jobs/{j}").json()["result"] for j in jobs]
    plan = Plan(base=preset("tiny", nose="conical"), noses=["conical"], speeds=[150.0], members=2)
    expected = json.loads(json.dumps(document(plan, {("conical", 150.0): summaries}, 2, 0.0)))
    assert done["noses"] == expected["noses"]
    pt = done["noses"]["conical"]["curve"][0]
    assert pt["members"] == 2 and pt["perforated_members"] == 2 and done["noses"]["conical"]["ballistic_limit"]["shots"] == 2
    assert len({tuple(two.get(f"/jobs/{j}").json()["scene"]["numerics"]["registration"]) for j in jobs}) == 2


# -- refine_limit: rounds of members added inside the bracket (service.jobs.sweeps), as `pdimpact sweep --refine-limit`

def test_a_refining_sweep_adds_members_inside_the_bracket_and_says_why_it_stopped(two):
    # tiny hemispherical: 30 m/s stops, 60 m/s goes through (a separated bracket: bisected), 2 runs to add
    body = {"noses": ["hemispherical"], "velocities": [30, 60], "preset": "tiny", "refine_limit": True,
            "tolerance": 2.0, "budget": 2}
    sweep = post(two, body).json()
    sid = sweep["id"]
    assert sweep["plan"]["refine_limit"] and sweep["plan"]["tolerance"] == 2.0 and sweep["plan"]["budget"] == 2
    assert sweep["refinement_stopped"] is None and sweep["refinement_budget_left"] == 2  # still refining
    seen = []

    def finished():
        s = two.get(f"/sweeps/{sid}").json()
        seen.append((s["progress"], s["members"], s["points_done"], len(s["noses"]["hemispherical"]["curve"])))
        return s if s["status"] in ("succeeded", "failed", "cancelled") else None
    done = wait_until(finished, 4 * JOB_S, f"sweep {sid} to end", interval=0.3)
    assert done["status"] == "succeeded", done["error"]
    # progress is over the runs the sweep may take (its first members + the budget left): it never falls
    assert [p for p, *_ in seen] == sorted(p for p, *_ in seen), seen
    assert {m for _, m, _, _ in seen} <= {2, 3, 4} and seen[-1][1] == 4 and done["progress"] == 1.0
    assert all(k == n for _, _, k, n in seen)  # the added points show on the curve as they finish
    assert done["members"] == 4 and done["points"] == 4 and done["plan"]["speeds"] == [30.0, 60.0]  # as given
    assert [p["impact_velocity"] for p in done["point_jobs"][:2]] == [30.0, 60.0]
    assert done["refinement_stopped"] == BUDGET_SPENT and done["refinement_budget_left"] == 0 and done["runs"] == 4
    ref = done["noses"]["hemispherical"]["refinement"]
    steps = [e["added"] for e in ref["added"]]
    assert ref["asked"] and ref["tolerance"] == 2.0 and steps[0] == 45.0 and 30.0 < steps[1] < 60.0  # bisection
    assert [p["impact_velocity"] for p in done["noses"]["hemispherical"]["curve"]] == sorted([30.0, 60.0, *steps])
    lim = done["noses"]["hemispherical"]["ballistic_limit"]
    assert ref["added"][-1]["interval"] == lim["interval"] and ref["interval_width"] == lim["interval"][1] - lim["interval"][0]
    assert two.app.state.store.get(sid)["result"]["refinement_stopped"] == BUDGET_SPENT  # the stored aggregate
    # the CLI's run_sweep on the same plan adds the same speeds and stops for the same reason
    cli = run_sweep(Plan(base=preset("tiny", nose="hemispherical", impact_velocity=60.0), noses=["hemispherical"],
                         speeds=[30.0, 60.0], refine=True, tolerance=2.0, budget=2, workers=1))
    assert [e["added"] for e in cli["noses"]["hemispherical"]["refinement"]["added"]] == steps
    assert cli["refinement_stopped"] == done["refinement_stopped"] and cli["refinement_budget_left"] == 0
    assert cli["noses"]["hemispherical"]["ballistic_limit"]["interval"] == lim["interval"]
    # the added members are ordinary jobs of this sweep, and go with it
    added = [j for p in done["point_jobs"][2:] for j in p["jobs"]]
    assert all(two.get(f"/jobs/{j}").json()["status"] == "succeeded" for j in added)
    assert two.delete(f"/sweeps/{sid}").status_code == 204
    assert all(two.get(f"/jobs/{j}").status_code == 404 for j in added)


def test_a_separated_bracket_within_the_tolerance_is_not_met_and_refines_on(two):
    # stops at 25 and 30, perforations at 60 and 65 m/s: V50's interval, 21.4-68.6 m/s, is within 50 m/s,
    # but rests on no estimated spread (separated shots): not met, so the one run of the budget bisects
    body = {"noses": ["hemispherical"], "velocities": [25, 30, 60, 65], "preset": "tiny", "refine_limit": True,
            "tolerance": 50.0, "budget": 1}
    sid = post(two, body).json()["id"]
    done = wait_until(lambda: (s := two.get(f"/sweeps/{sid}").json())["status"] in ("succeeded", "failed") and s,
                      3 * JOB_S, "the sweep to end", interval=0.3)
    assert done["status"] == "succeeded" and done["members"] == 5 and done["progress"] == 1.0
    assert done["refinement_stopped"] == BUDGET_SPENT and done["refinement_budget_left"] == 0
    ref = done["noses"]["hemispherical"]["refinement"]
    assert [e["added"] for e in ref["added"]] == [45.0] and ref["met"] is False


def test_a_refinement_budget_over_a_queue_cap_is_422_naming_the_cap(bare):
    # 2 first runs + 19 to add: over the per-client cap of 20 queued jobs (the tests' settings)
    body = {"noses": ["blunt"], "velocities": [30, 60], "preset": "tiny", "refine_limit": True}
    p = assert_problem(bare.post("/sweeps", json={**body, "budget": 19}), 422)
    assert p["type"].endswith("over-queue-cap") and "cap of 20 queued jobs" in p["detail"] and "21 jobs" in p["detail"]
    assert p["errors"][0]["field"] == "budget" and p["errors"][0]["allowed"] == {"le": 20}
    # left out, the budget is what the cap leaves after the first runs (18 here), not the CLI's 48
    r = bare.post("/sweeps", json=body, headers={"Idempotency-Key": "refine-default"})
    assert r.status_code == 202, r.text
    assert r.json()["plan"]["budget"] == 18
    assert bare.post(f"/sweeps/{r.json()['id']}/cancel").json()["status"] == "cancelled"
    # a sweep whose first runs fill the cap leaves no room even for one point: 422 naming the budget
    p = assert_problem(bare.post("/sweeps", json={**body, "ensemble": 10}), 422)
    assert p["errors"][0]["field"] == "budget"
    r = bare.post("/sweeps", json={**body, "budget": 18}, headers={"Idempotency-Key": "refine-18"})  # 20 in all: fits
    assert r.status_code == 202, r.text
    ok = r.json()
    assert ok["members"] == 2 and ok["plan"]["budget"] == 18 and ok["progress"] == 0.0
    # the refinement is part of the sweep's identity: the key again with another budget is refused
    p = assert_problem(bare.post("/sweeps", json={**body, "budget": 17}, headers={"Idempotency-Key": "refine-18"}), 422)
    assert p["type"].endswith("idempotency-key-reused")
    assert bare.post("/sweeps", json={**body, "budget": 18}, headers={"Idempotency-Key": "refine-18"}).json()["id"] == ok["id"]
    assert bare.post(f"/sweeps/{ok['id']}/cancel").json()["status"] == "cancelled"
    assert bare.delete(f"/sweeps/{ok['id']}").status_code == 204


def test_a_member_a_guard_stopped_is_no_shot_and_the_sweep_ends_as_the_cli_does(two):
    # tiny hemispherical with a 1e-3 energy guard: the rebound at 40 m/s (ledger ~2.4e-3) is stopped, the
    # perforation at 150 m/s (~4.6e-4) is not (tests/engine/test_sweep.py). The sweep once failed whole.
    body = {"noses": ["hemispherical"], "velocities": [40, 150], "preset": "tiny",
            "numerics": {"max_energy_error": 1e-3}}
    sid = post(two, body).json()["id"]
    done = wait_until(lambda: (s := two.get(f"/sweeps/{sid}").json())["status"] in ("succeeded", "failed") and s,
                      2 * JOB_S, "the sweep to end", interval=0.5)
    assert done["status"] == "succeeded" and done["error"] is None, done["error"]
    assert done["members_by_status"] == {"queued": 0, "running": 0, "succeeded": 1, "failed": 1, "cancelled": 0}
    assert done["points_done"] == 2 and [p["status"] for p in done["point_jobs"]] == ["no_shot", "succeeded"]
    (failed,) = done["failed_runs"]
    assert failed["nose"] == "hemispherical" and failed["impact_velocity"] == 40.0
    assert "energy balance error" in failed["error"] and "max_energy_error = 0.001" in failed["error"]
    curve = done["noses"]["hemispherical"]["curve"]
    assert [p["impact_velocity"] for p in curve] == [150.0] and done["runs"] == 2
    # the same document as pdimpact sweep's run_sweep on the same plan (its wall time aside)
    cli = run_sweep(Plan(base=preset("tiny", nose="hemispherical", impact_velocity=150.0,
                                     numerics={"max_energy_error": 1e-3}),
                         noses=["hemispherical"], speeds=[40.0, 150.0], workers=1))
    cli = json.loads(json.dumps(cli))
    assert done["failed_runs"] == cli["failed_runs"] and done["warnings"] == cli["warnings"]
    for doc in (done, cli):  # each run's own wall time aside
        for pt in doc["noses"]["hemispherical"]["curve"]:
            pt.pop("wall_time_s")
    assert done["noses"] == cli["noses"] and done["final"]
    assert done["progress"] == 1.0  # the stopped member ended: it once kept its partial progress (0.5 here)
    assert two.delete(f"/sweeps/{sid}").status_code == 204
    # every member stopped: nothing was measured, so the sweep fails with the first run's problem
    sid = post(two, {**body, "velocities": [40]}).json()["id"]
    gone = wait_until(lambda: (s := two.get(f"/sweeps/{sid}").json())["status"] in ("succeeded", "failed") and s,
                      2 * JOB_S, "the sweep to end", interval=0.5)
    assert gone["status"] == "failed" and gone["error"]["type"].endswith(":simulation-stopped")
    assert len(gone["failed_runs"]) == 1 and gone["noses"]["hemispherical"]["curve"] == []
    assert two.delete(f"/sweeps/{sid}").status_code == 204
