"""FastAPI TestClient over tiny plates, with one real worker process: submit, poll, every result
route, PNG sizes, HDF5 against JSON, caching, idempotency, listing, SSE, cancel and delete."""
from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest
from matplotlib import image as mpimg
from svc_helpers import SUMMARY_KEYS, assert_problem, long_job, tiny, wait_progress, wait_status

from engine.columns import HISTORY_UNITS, LEDGER_TERMS, LEDGER_UNIT, column
from service.results.render import DAMAGE_CMAP, ENERGY_SIZE, NO_MATERIAL, SNAPSHOT_SIZE, VELOCITY_SIZE


def submit(client, body, **headers) -> dict:
    r = client.post("/jobs", json=body, headers=headers)
    assert r.status_code == 202, r.text
    assert r.headers["location"] == f"/jobs/{r.json()['id']}"
    return r.json()


def png_size(data: bytes) -> tuple:
    img = mpimg.imread(io.BytesIO(data), format="png")
    return img.shape[1], img.shape[0]


@pytest.fixture(scope="module")
def done(api):
    """One finished conical 150 m/s tiny job (the README's example)."""
    job = submit(api, tiny("conical", 150.0))
    assert job["status"] == "queued" and job["result"] is None and job["error"] is None
    return wait_status(api, job["id"], ("succeeded", "failed"))


def test_job_succeeds_with_the_contract_keys(done):
    assert done["status"] == "succeeded", done["error"]
    assert done["progress"] == 1.0 and done["error"] is None and done["cached"] is False
    r = done["result"]
    assert set(r) == SUMMARY_KEYS
    assert r["perforated"] and r["outcome"] == "perforated" and 0 < r["residual_velocity"] < 150
    assert r["preset"] == "tiny" and r["scene_hash"] == done["scene_hash"]
    assert done["created_at"] <= done["started_at"] <= done["finished_at"]
    assert done["simulated_time"] == pytest.approx(r["simulated_time"])


def test_residual_velocity_json_and_text(api, done):
    jid, rv = done["id"], done["result"]["residual_velocity"]
    body = api.get(f"/jobs/{jid}/residual-velocity").json()
    assert body == {"residual_velocity": rv, "unit": "m/s", "perforated": True, "outcome": "perforated",
                    "decided": True, "uncertainty": done["result"]["residual_velocity_uncertainty"]}
    t = api.get(f"/jobs/{jid}/residual-velocity", headers={"Accept": "text/plain"})
    assert t.headers["content-type"].startswith("text/plain")
    assert t.text.endswith("\n") and float(t.text) == rv
    # */* and an explicit JSON preference stay JSON
    for accept in ("*/*", "application/json, text/plain;q=0.5"):
        assert api.get(f"/jobs/{jid}/residual-velocity", headers={"Accept": accept}).json()["unit"] == "m/s"


def test_velocity_series_matches_the_hdf5_file(api, done, tmp_path):
    jid = done["id"]
    v = api.get(f"/jobs/{jid}/velocity").json()
    n = len(v["time"])
    assert n > 10 and all(len(v[k]) == n for k in ("velocity", "contact_force", "tip_z"))
    assert set(v["energies"]) >= {"ke_projectile", "ke_plate", "elastic", "plastic", "broken", "contact_loss"}
    # units and labels are the engine's table (engine.columns), the ledger's terms in its order
    assert list(v["energies"]) == list(LEDGER_TERMS)
    series = ("time", "velocity", "tip_z", "contact_force")
    assert v["units"] == {**{k: HISTORY_UNITS[k] for k in series}, "energies": LEDGER_UNIT,
                          "balance_error": HISTORY_UNITS["balance_error"]}
    assert list(v["units"]) == ["time", "velocity", "tip_z", "contact_force", "energies", "balance_error"]
    assert v["labels"] == {k: column(k).label for k in (*series, *LEDGER_TERMS, "balance_error")}
    assert v["labels"]["velocity"] == "projectile velocity" and v["units"]["energies"] == "J"
    assert v["velocity"][0] == 150.0 and v["velocity"][-1] == pytest.approx(done["result"]["residual_velocity"])
    h5 = api.get(f"/jobs/{jid}/result.h5")
    assert h5.status_code == 200 and h5.headers["content-type"] == "application/x-hdf5"
    path = tmp_path / f"{jid}.h5"
    path.write_bytes(h5.content)
    with h5py.File(path, "r") as f:
        assert json.loads(f.attrs["summary"]) == done["result"]
        np.testing.assert_array_equal(f["history/time"][()], v["time"])
        np.testing.assert_array_equal(f["history/velocity"][()], v["velocity"])
        np.testing.assert_array_equal(f["history/contact_force"][()], v["contact_force"])
        np.testing.assert_array_equal(f["history/plastic"][()], v["energies"]["plastic"])
        times = [float(f[f"snapshots/{k}"].attrs["time"]) for k in sorted(f["snapshots"], key=int)]
        n_points = f["plate/reference"].shape[0]  # the whole plate, mirrored from the model
        assert n_points == 4 * f["points/reference"].shape[0]
    snaps = api.get(f"/jobs/{jid}/snapshots").json()["snapshots"]
    assert [s["time"] for s in snaps] == times and [s["index"] for s in snaps] == list(range(len(times)))
    x = api.get(f"/jobs/{jid}/result.xdmf")
    assert x.status_code == 200
    grids = ET.fromstring(x.content).iter("Grid")
    items = [d.text for d in ET.fromstring(x.content).iter("DataItem")]
    assert all(t.startswith(f"{jid}.h5:/plate/") for t in items)  # beside {jid}.xdmf once both are saved
    assert f'NumberOfElements="{n_points}" NodesPerElement="1"' in x.text and len(list(grids)) == len(times) + 1


def test_pngs_decode_with_the_advertised_size_and_are_cached(api, done):
    jid = done["id"]
    v = api.get(f"/jobs/{jid}/velocity.png")
    assert v.status_code == 200 and v.headers["content-type"] == "image/png"
    assert png_size(v.content) == VELOCITY_SIZE
    snaps = api.get(f"/jobs/{jid}/snapshots").json()["snapshots"]
    for s in snaps:
        r = api.get(s["png"])
        assert r.status_code == 200 and png_size(r.content) == SNAPSHOT_SIZE
        img = mpimg.imread(io.BytesIO(r.content), format="png")
        assert img[..., :3].std() > 0.05  # not a blank canvas
    again = api.get(snaps[-1]["png"])
    assert again.content == r.content  # served from the file rendered the first time
    assert_problem(api.get(f"/jobs/{jid}/snapshots/{len(snaps)}.png"), 404)
    assert_problem(api.get(f"/jobs/{jid}/snapshots/-1.png"), 404)
    assert_problem(api.get(f"/jobs/{jid}/snapshots/x.png"), 404)


def svg_root(resp) -> ET.Element:
    assert resp.status_code == 200 and resp.headers["content-type"] == "image/svg+xml", resp.text[:300]
    root = ET.fromstring(resp.content)
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    return root


def test_svgs_beside_the_pngs_with_the_same_figures(api, done):
    jid = done["id"]
    links = api.get(f"/jobs/{jid}").json()["links"]
    assert {"velocity_svg", "energy_png", "energy_svg"} <= set(links)
    v = svg_root(api.get(links["velocity_svg"]))
    assert v.attrib["width"] == f"{VELOCITY_SIZE[0] * 72 / 100:g}pt"  # same layout: 1 px = 1/100 in
    snaps = api.get(f"/jobs/{jid}/snapshots").json()["snapshots"]
    assert all(s["svg"] == f"/jobs/{jid}/snapshots/{s['index']}.svg" for s in snaps)
    last = api.get(snaps[-1]["svg"])
    root = svg_root(last)
    assert root.attrib["width"] == f"{SNAPSHOT_SIZE[0] * 72 / 100:g}pt"
    images = root.findall(".//{http://www.w3.org/2000/svg}image")
    assert images  # the point clouds are embedded rasters, the axes and text vectors
    assert api.get(snaps[-1]["svg"]).content == last.content  # cached
    assert_problem(api.get(f"/jobs/{jid}/snapshots/{len(snaps)}.svg"), 404)
    assert_problem(api.get(f"/jobs/{jid}/snapshots/x.svg"), 404)


def test_figures_say_mus_mark_the_decided_time_and_have_legends(api, done):
    jid, r = done["id"], done["result"]
    decided = f"decided: perforated at {r['decided_time'] * 1e6:.1f} µs"
    for route in ("velocity.svg", "energy.svg", "snapshots/0.svg"):
        text = api.get(f"/jobs/{jid}/{route}").text
        assert "µs" in text and "(us)" not in text, route
        assert decided in text, route  # legend entry (velocity, energy) or title (snapshot)
    v = api.get(f"/jobs/{jid}/velocity.svg").text
    assert "projectile velocity (m/s)" in v and "contact force (kN)" in v and 'id="legend_1"' in v
    e = api.get(f"/jobs/{jid}/energy.svg").text
    for label in ("plastic", "broken bonds", "plate kinetic", "projectile's loss of kinetic energy"):
        assert label in e, label
    s0 = api.get(f"/jobs/{jid}/snapshots/0.svg").text
    assert "no material (hole, outside)" in s0 and "clamped ring" in s0
    assert "equal aspect" in s0 or "z exaggerated ×" in s0


def test_the_section_goes_through_an_off_centre_impact_axis(api):
    """With the impact point 3 mm off centre the section is the row through it, and says where (on a
    30 mm span: on tiny's 20 mm the section would reach the clamped rim, which is refused)."""
    job = submit(api, tiny("conical", 150.0, projectile={"axis_y": 0.003}, plate={"span_diameter": 0.03}))
    jid = wait_status(api, job["id"], ("succeeded", "failed"))["id"]
    snaps = api.get(f"/jobs/{jid}/snapshots").json()["snapshots"]
    last = api.get(snaps[-1]["svg"]).text
    assert "section y = 3 mm (impact axis)" in last
    with h5py.File(api.app.state.store.get(jid)["result_path"]) as f:
        ref, dmg = f["points/reference"][:], f[f"snapshots/{len(snaps) - 1}/damage"][:]
    # and the hole is there: the broken points gather about y = 3 mm (within one dx, 0.5 mm; the
    # nearer clamp may pull them a little), not about the plate's centre
    broken = dmg > 0.5
    assert broken.sum() > 100 and abs(ref[broken, 1].mean() - 0.003) < 5e-4, ref[broken, 1].mean()


def test_energy_png_and_snapshot_background(api, done):
    jid = done["id"]
    e = api.get(f"/jobs/{jid}/energy.png")
    assert e.status_code == 200 and e.headers["content-type"] == "image/png"
    assert png_size(e.content) == ENERGY_SIZE
    snaps = api.get(f"/jobs/{jid}/snapshots").json()["snapshots"]
    img = mpimg.imread(io.BytesIO(api.get(snaps[-1]["png"]).content), format="png")[..., :3]
    # where there is no material (the top view's corners outside the disc, the hole) the axes are
    # grey, and no damage colour comes near that grey: a broken point never looks like a hole
    grey = float(NO_MATERIAL)
    top_view = img[:, : int(img.shape[1] * 0.4)]
    assert np.mean(np.all(np.abs(top_view - grey) < 0.02, axis=-1)) > 0.05
    from matplotlib import colormaps
    cmap = colormaps[DAMAGE_CMAP](np.linspace(0, 1, 256))[:, :3]
    assert np.abs(cmap - grey).max(axis=1).min() > 0.15  # the map never comes near the background


def test_identical_scene_is_served_from_the_cache(api, done):
    again = submit(api, tiny("conical", 150.0))
    assert again["id"] != done["id"]
    assert again["status"] == "succeeded" and again["cached"] is True and again["cached_from"] == done["id"]
    assert again["result"] == done["result"]
    h5_a = api.get(f"/jobs/{done['id']}/result.h5").content
    assert api.get(f"/jobs/{again['id']}/result.h5").content == h5_a
    # never simulated: no worker claimed it
    store = api.app.state.store
    assert [e["kind"] for e in store.events(again["id"])] == ["cached"]
    # deleting the cached copy leaves the original intact (hard link, not shared file)
    assert api.delete(f"/jobs/{again['id']}").status_code == 204
    assert api.get(f"/jobs/{done['id']}/result.h5").content == h5_a


def test_idempotency_key_makes_retries_safe(api):
    body = tiny("hemispherical", 140.0)
    first = submit(api, body, **{"Idempotency-Key": "retry-1"})
    r = api.post("/jobs", json=body, headers={"Idempotency-Key": "retry-1"})
    assert r.status_code == 202 and r.json()["id"] == first["id"]
    assert r.headers["idempotent-replayed"] == "true"
    p = assert_problem(api.post("/jobs", json=tiny("blunt", 140.0), headers={"Idempotency-Key": "retry-1"}), 422)
    assert p["type"].endswith("idempotency-key-reused")
    job = wait_status(api, first["id"], ("succeeded", "failed"))
    assert job["status"] == "succeeded"
    assert [e["kind"] for e in api.app.state.store.events(first["id"])].count("claimed") == 1


def test_list_with_status_filter_and_pagination(api, done):
    all_jobs = api.get("/jobs?limit=500").json()
    assert all_jobs["total"] == len(all_jobs["jobs"]) >= 1
    page = api.get("/jobs?status=succeeded&limit=1").json()
    assert page["limit"] == 1 and len(page["jobs"]) == 1 and page["jobs"][0]["status"] == "succeeded"
    if page["total"] > 1:
        nxt = api.get(page["next"]).json()
        assert nxt["offset"] == 1 and nxt["jobs"][0]["id"] != page["jobs"][0]["id"]
    assert api.get("/jobs?status=failed").json()["jobs"] == [] or all(
        j["status"] == "failed" for j in api.get("/jobs?status=failed").json()["jobs"])
    assert "scene" not in page["jobs"][0] and page["jobs"][0]["nose"]


def test_progress_as_server_sent_events(api):
    job = submit(api, tiny("blunt", 160.0))
    events = []
    with api.stream("GET", f"/jobs/{job['id']}/events") as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        kind = None
        for line in r.iter_lines():
            if line.startswith("event: "):
                kind = line[7:]
            elif line.startswith("data: "):
                events.append((kind, json.loads(line[6:])))
                if kind == "end" or len(events) > 500:
                    break
    kinds = [k for k, _ in events]
    assert kinds[-1] == "end" and set(kinds[:-1]) <= {"progress"}
    progress = [d["progress"] for _, d in events]
    assert progress == sorted(progress) and progress[-1] == 1.0
    assert events[-1][1]["status"] == "succeeded"


def test_cancel_running_and_queued_jobs_then_delete(api, tmp_path):
    running = submit(api, long_job(151.0))
    queued = submit(api, tiny("conical", 152.0))
    wait_progress(api, running["id"], 0.01)
    r = api.post(f"/jobs/{queued['id']}/cancel")  # queued behind the long job: cancelled at once
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    r = api.post(f"/jobs/{running['id']}/cancel")
    assert r.status_code == 202 and r.json()["cancel_requested"] is True
    assert_problem(api.delete(f"/jobs/{running['id']}"), 409)
    job = wait_status(api, running["id"], ("cancelled", "succeeded", "failed"), timeout=60)
    assert job["status"] == "cancelled" and job["result"] is None and job["progress"] < 0.5
    assert api.post(f"/jobs/{running['id']}/cancel").status_code == 200  # cancelling again is harmless
    files = api.app.state.settings.results_dir / running["id"]
    assert api.delete(f"/jobs/{running['id']}").status_code == 204
    assert not files.exists()
    assert_problem(api.get(f"/jobs/{running['id']}"), 404)


def test_cancel_or_delete_a_finished_job(api, done):
    p = assert_problem(api.post(f"/jobs/{done['id']}/cancel"), 409)
    assert p["job_status"] == "succeeded"


def test_time_step_above_the_bound_is_refused_before_queueing(api):
    before = api.get("/jobs").json()["total"]
    r = api.post("/jobs", json=tiny(numerics={"dt": 1e-6}))  # above the stable time step
    e = assert_problem(r, 422)
    assert e["type"].endswith("invalid-scene") and "numerics.dt" in e["detail"] and "stable bound" in e["detail"]
    assert e["errors"][0]["field"] == "numerics.dt"
    assert api.get("/jobs").json()["total"] == before  # nothing was queued
    ok = api.post("/jobs", json=tiny(numerics={"dt": 5e-8}))  # under the bound (8.3e-8 s on tiny)
    assert ok.status_code == 202, ok.text


def test_a_corrupt_result_file_is_a_410_problem_without_traceback(api):
    job = wait_status(api, submit(api, tiny("hemispherical", 170.0))["id"], ("succeeded",))
    path = api.app.state.store.get(job["id"])["result_path"]
    with open(path, "r+b") as f:  # the real file, overwritten: h5py cannot open it
        f.write(b"\0" * 4096)
    p = assert_problem(api.get(f"/jobs/{job['id']}/velocity"), 410)
    assert p["type"].endswith(":result-corrupt") and job["id"] in p["detail"]
    assert api.get("/health").status_code == 200


def test_an_undecided_job_says_so_in_json_and_text(api):
    job = wait_status(api, submit(api, tiny("hemispherical", 151.0, numerics={"max_time": 20e-6}))["id"],
                      ("succeeded", "failed"))
    assert job["status"] == "succeeded", job["error"]
    r = job["result"]
    assert r["outcome"] == "undecided" and r["decided"] is False and r["residual_velocity_uncertainty"] is None
    assert any("undecided" in w for w in r["warnings"])
    body = api.get(f"/jobs/{job['id']}/residual-velocity").json()
    assert body["decided"] is False and body["outcome"] == "undecided"
    text = api.get(f"/jobs/{job['id']}/residual-velocity", headers={"Accept": "text/plain"}).text
    assert text.endswith(" undecided\n") and float(text.split()[0]) == r["residual_velocity"]


def test_an_ensemble_runs_its_members_as_jobs_and_reports_them_as_one(api):
    job = submit(api, tiny("hemispherical", 152.0, ensemble=2))
    assert job["status"] in ("queued", "running") and len(job["ensemble_members"]) == 2 and job["result"] is None
    members = [m["id"] for m in job["ensemble_members"]]
    assert job["links"]["members"] == [f"/jobs/{m}" for m in members]
    # members are jobs of their own, with their own impact point; the list shows the ensemble once
    listed = [j["id"] for j in api.get("/jobs?limit=500").json()["jobs"]]
    assert job["id"] in listed and not set(members) & set(listed)
    for m in members:  # the members end: the ensemble's end is stored by the last one's write, not by a read
        wait_status(api, m, ("succeeded", "failed"))
    stored = api.app.state.store.get(job["id"])
    assert stored["status"] == "succeeded" and stored["result"]["ensemble"]["members"] == 2
    done = wait_status(api, job["id"], ("succeeded", "failed"))
    assert done["status"] == "succeeded", done["error"]
    r = done["result"]
    assert r == stored["result"]
    assert set(r) == SUMMARY_KEYS | {"ensemble"}
    e = r["ensemble"]
    singles = [api.get(f"/jobs/{m}").json() for m in members]
    v = [s["result"]["residual_velocity"] for s in singles]
    assert e["members"] == 2 and e["residual_velocity"] == v and r["residual_velocity"] == pytest.approx(sum(v) / 2)
    assert [s["scene"]["numerics"]["registration"] for s in singles] == e["registrations"]
    assert all(s["scene"]["numerics"]["symmetry"] == "auto" and s["result"]["discretisation"]["symmetry"] == "full"
               for s in singles)
    # tiny's lattice has coarse's calibration (extrapolated): the mean's spread folded in
    assert r["residual_velocity_uncertainty"] >= e["std"] / 2 ** 0.5 and "ensemble of 2" in r["uncertainty_method"]
    assert api.get(f"/jobs/{done['id']}/residual-velocity").json()["residual_velocity"] == r["residual_velocity"]
    assert assert_problem(api.get(f"/jobs/{done['id']}/velocity"), 409)["type"].endswith("ensemble-has-no-fields")
    # the same ensemble again is served from its members' results at once
    again = submit(api, tiny("hemispherical", 152.0, ensemble=2))
    assert again["status"] == "succeeded" and again["result"]["residual_velocity"] == r["residual_velocity"]
    assert api.delete(f"/jobs/{done['id']}").status_code == 204
    assert all(api.get(f"/jobs/{m}").status_code == 404 for m in members)


def test_an_ensemble_of_one_member_is_refused(api):
    p = assert_problem(api.post("/jobs", json=tiny("hemispherical", 150.0, ensemble=1)), 422)
    assert any(e["field"] == "ensemble" for e in p["errors"])


def test_pngs_render_in_processes_of_their_own_and_survive_one_dying(api, done):
    import os
    import signal

    jid = done["id"]
    figures = api.app.state.figures
    assert api.get(f"/jobs/{jid}/snapshots/0.png").status_code == 200
    pids = list(figures._pool._processes)  # the render pool's processes
    assert pids and os.getpid() not in pids  # matplotlib ran outside the web process
    for pid in pids:
        os.kill(pid, signal.SIGKILL)
    from service.results.files import figure_path

    n = len(api.get(f"/jobs/{jid}/snapshots").json()["snapshots"])
    figure_path(figures.results_dir, jid, f"snapshot-{n - 1}.png").unlink(missing_ok=True)  # must render again
    r = api.get(f"/jobs/{jid}/snapshots/{n - 1}.png")  # rendered by a fresh pool
    assert r.status_code == 200 and png_size(r.content) == SNAPSHOT_SIZE


def test_an_ensemble_a_member_failed_while_another_runs_can_be_cancelled_then_deleted(bare):
    # once 409 job-finished on cancel and 409 "cancel it first" on delete at the same time
    store = bare.app.state.store
    group = bare.post("/jobs", json={**tiny("conical", 163.0), "ensemble": 3}).json()
    members = [m["id"] for m in group["ensemble_members"]]
    running = [store.claim("w", 0, 60.0)["id"] for _ in range(2)]  # two members run, one is queued
    assert set(running) < set(members)
    assert store.fail(running[0], "w", {"type": "tag:pdimpact,2025:worker-lost", "title": "Worker lost", "status": 500})
    store.db.execute("UPDATE jobs SET cancel_requested = 0 WHERE id = ?", [running[1]])  # as before the failure's own cancel
    shown = bare.get(f"/jobs/{group['id']}").json()
    assert shown["status"] == "failed"
    p = assert_problem(bare.delete(f"/jobs/{group['id']}"), 409)  # a member runs unasked to stop: cancel first
    assert f"cancel it first (POST /jobs/{group['id']}/cancel)" in p["detail"], p
    r = bare.post(f"/jobs/{group['id']}/cancel")
    assert r.status_code == 202, r.json()
    assert store.get(running[1])["cancel_requested"]
    p = assert_problem(bare.delete(f"/jobs/{group['id']}"), 409)
    assert "still stopping" in p["detail"], p
    assert store.cancelled(running[1], "w")
    assert bare.delete(f"/jobs/{group['id']}").status_code == 204
