"""What the lab page needs from the service (issue 19), against the real app, SQLite and one real
worker: a job's label (stored, returned, searched), the cost estimate (POST /estimate and the 202),
waiting_for once per listing, figure options (size, resolution, dark scheme; 422 naming the field),
the figures' metadata and SVG text, one section scale over all snapshots, and the HDF5 file's
units, date and version."""
from __future__ import annotations

import io
import math
import re
import threading
import zlib

import h5py
import pytest
from svc_helpers import assert_problem, long_job, tiny, wait_status, wait_until

import engine
from engine.columns import column
from service.results.render import SNAPSHOT_SIZE

V = 147.25  # a speed no other test module uses: its own scene, no cache hits from elsewhere


@pytest.fixture(scope="module")
def done(api):
    """One finished tiny job with a label and three snapshots."""
    r = api.post("/jobs", json={**tiny("blunt", V, numerics={"snapshots": 3}), "label": "plate B7, 2nd shot"})
    assert r.status_code == 202, r.text
    job = wait_status(api, r.json()["id"], ("succeeded", "failed"))
    assert job["status"] == "succeeded", job
    return {"posted": r.json(), "job": job}


def _png_text(data: bytes) -> dict:
    """The tEXt/iTXt chunks of a PNG."""
    out, pos = {}, 8
    while pos < len(data):
        n = int.from_bytes(data[pos:pos + 4], "big")
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        if kind == b"tEXt":
            k, _, v = body.partition(b"\0")
            out[k.decode("latin-1")] = v.decode("latin-1")
        elif kind == b"zTXt":
            k, _, v = body.partition(b"\0")
            out[k.decode("latin-1")] = zlib.decompress(v[1:]).decode("latin-1")
        elif kind == b"iTXt":
            k, _, rest = body.partition(b"\0")
            comp, rest = rest[0], rest[2:]
            _, _, rest = rest.partition(b"\0")
            _, _, text = rest.partition(b"\0")
            out[k.decode()] = (zlib.decompress(text) if comp else text).decode()
        pos += 12 + n
    return out


def _png_size(data: bytes) -> tuple:
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_a_label_is_stored_returned_and_searched_and_never_changes_the_scene(api, done):
    posted, job = done["posted"], done["job"]
    assert posted["label"] == job["label"] == "plate B7, 2nd shot"
    listed = api.get("/jobs", params={"q": "b7, 2ND"}).json()  # case-insensitive, any part of it
    assert [j["id"] for j in listed["jobs"]] == [job["id"]] and listed["jobs"][0]["label"] == job["label"]
    assert api.get("/jobs", params={"q": "%"}).json()["total"] == 0  # LIKE wildcards are plain text
    assert job["id"] in [j["id"] for j in api.get("/jobs", params={"q": job["id"][:6]}).json()["jobs"]]
    # the same scene without a label is the same scene: a cache hit with the same hash
    again = api.post("/jobs", json=tiny("blunt", V, numerics={"snapshots": 3})).json()
    assert again["scene_hash"] == job["scene_hash"] and again["cached"] and again["label"] is None
    # paging keeps the search: next names q
    for k in range(3):
        api.post("/jobs", json={**tiny("blunt", V, numerics={"snapshots": 3}), "label": f"sweep {k}"})
    page = api.get("/jobs", params={"q": "sweep", "limit": 2}).json()
    assert page["total"] == 3 and len(page["jobs"]) == 2 and "q=sweep" in page["next"]
    assert len(api.get(page["next"]).json()["jobs"]) == 1


@pytest.mark.parametrize("label, why", [("x" * 201, "at most 200"), ("two\nlines", "pattern"),
                                        ("two\u2028lines", "pattern"), ("c1\x85", "pattern"), (7, "string"),
                                        ("", "at least 1")])
def test_a_bad_label_is_422_naming_it(bare, label, why):
    body = assert_problem(bare.post("/jobs", json={**tiny(), "label": label}), 422)
    assert body["errors"][0]["field"] == "label", body
    assert why in body["errors"][0]["message"], body


def test_the_estimate_counts_what_the_run_did(api, done):
    r = done["job"]["result"]
    est = done["posted"]["estimate"]
    assert est["points"] == r["n_points"] and est["time_step"] == pytest.approx(r["dt"])
    assert est["steps_to_cap"] == math.ceil(done["job"]["end_time"] / r["dt"])
    assert est["steps_to_expected_end"] <= est["steps_to_cap"] and est["members"] == 1
    assert 0 < est["wall_time_s"]["low"] < est["wall_time_s"]["high"] and est["large"] is False
    # POST /estimate queues nothing and, with a run finished here, learns from it
    total = api.get("/jobs").json()["total"]
    again = api.post("/estimate", json=tiny("blunt", V + 1)).json()["estimate"]
    assert again["basis"].startswith("measured on this service's") and api.get("/jobs").json()["total"] == total
    lo, hi = again["wall_time_s"]["low"], again["wall_time_s"]["high"]
    assert lo <= r["wall_time_s"] * 2 and hi >= r["wall_time_s"] / 2  # a tiny run's own size: its time
    # far beyond the presets: flagged, with the reason; an ensemble counts its members
    big = api.post("/estimate", json=tiny(plate={"span_diameter": 0.15})).json()["estimate"]
    assert big["large"] and "times those of the tiny preset" in big["large_reason"] and big["points"] > 40 * est["points"]
    ens = api.post("/estimate", json={**tiny("blunt", V), "ensemble": 3}).json()["estimate"]
    assert ens["members"] == 3
    # the same refusals as POST /jobs
    bad = assert_problem(api.post("/estimate", json=tiny(plate={"thickness": -1})), 422)
    assert bad["errors"][0]["field"] == "plate.thickness"
    assert_problem(api.post("/estimate", content=b"{", headers={"content-type": "application/json"}), 400)


def test_waiting_for_is_worked_out_once_per_listing_and_a_running_job_shows_its_live_velocity(api):
    store = api.app.state.store
    first = api.post("/jobs", json=long_job(148.5)).json()["id"]
    wait_status(api, first, ("running",))
    queued = [api.post("/jobs", json=tiny("conical", 148.6 + k / 10)).json()["id"] for k in range(3)]
    calls = []
    running, supervisor = store.running, api.app.state.executor._thread
    # the real store, its calls from the request counted (the pool's supervisor reaps meanwhile)
    store.running = lambda: (threading.current_thread() is not supervisor and calls.append(1)) or running()
    try:
        listed = api.get("/jobs", params={"status": "queued"}).json()["jobs"]
    finally:
        del store.running
    assert {j["id"] for j in listed} >= set(queued)
    assert all(j["waiting_for"] == "all 1 worker(s) are running jobs; it starts when one is free" for j in listed)
    assert len(calls) == 1, calls
    # while it runs, its v(t) so far (written with the heartbeat): times rising, the speed below impact
    def live_rows():
        got = api.get(f"/jobs/{first}/live").json()
        assert got["status"] == "running", got["status"]
        return got if len(got["time"]) >= 3 else None
    got = wait_until(live_rows, 60, "the running job's live v(t)")
    assert got["units"] == {"time": "s", "velocity": "m/s"}
    assert got["labels"] == {"time": column("time").label, "velocity": column("velocity").label}
    assert got["time"] == sorted(got["time"]) and got["time"][0] == 0.0
    assert all(0 < v <= 148.5 + 1e-9 for v in got["velocity"]) and got["velocity"][0] == pytest.approx(148.5)
    assert api.get(f"/jobs/{queued[0]}/live").json()["time"] == []  # queued: nothing yet
    api.post(f"/jobs/{first}/cancel")
    for jid in queued:
        wait_status(api, jid, ("succeeded", "failed"))


def test_figure_options_size_resolution_and_scheme(api, done):
    jid = done["job"]["id"]
    png = api.get(f"/jobs/{jid}/velocity.png", params={"width_in": 3.5, "dpi": 300})
    assert png.status_code == 200 and _png_size(png.content) == (1050, round(1050 * 500 / 900))
    assert _png_size(api.get(f"/jobs/{jid}/velocity.png").content) == (900, 500)  # the default is unchanged
    snap = api.get(f"/jobs/{jid}/snapshots/0.png", params={"width_in": 6, "dpi": 100}).content
    assert _png_size(snap) == (600, round(600 * SNAPSHOT_SIZE[1] / SNAPSHOT_SIZE[0]))
    for params, name, lo, hi in (({"width_in": 0.5}, "width_in", 1.0, 20.0), ({"dpi": 5000}, "dpi", 50, 600),
                                 ({"width_in": "wide"}, "width_in", None, None)):
        body = assert_problem(api.get(f"/jobs/{jid}/energy.svg", params=params), 422)
        item = body["errors"][0]
        assert item["field"] == name, body
        if lo is not None:
            assert item["allowed"] == ({"ge": lo} if name in params and params[name] < lo else {"le": hi}), body
    assert_problem(api.get(f"/jobs/{jid}/velocity.png", params={"scheme": "pink"}), 422)
    # the dark scheme: a dark page around the plots (the corner pixel of the figure)
    pytest.importorskip("matplotlib")
    from matplotlib import image

    for scheme, dark in (("light", False), ("dark", True)):
        data = api.get(f"/jobs/{jid}/snapshots/1.png", params={"scheme": scheme}).content
        corner = image.imread(io.BytesIO(data), format="png")[2, 2, :3]
        assert (corner.sum() < 0.6) == dark, (scheme, corner)


def test_figures_name_their_scene_version_and_date_and_svg_text_is_text(api, done):
    jid, job = done["job"]["id"], done["job"]
    path = api.app.state.store.get(jid)["result_path"]
    with h5py.File(path) as f:
        created = f.attrs["created"]
    meta = _png_text(api.get(f"/jobs/{jid}/velocity.png").content)
    assert job["scene_hash"] in meta["Source"] and meta["Software"] == f"pdimpact {engine.__version__}"
    assert meta["Creation Time"] == created and '"projectile"' in meta["Description"]
    svg = api.get(f"/jobs/{jid}/energy.svg").text
    assert "<text" in svg and "energy (J)" in svg  # text, not glyph paths
    assert f"<dc:date>{created}</dc:date>" in svg and job["scene_hash"] in svg and engine.__version__ in svg


def test_the_section_keeps_one_scale_over_every_snapshot(api, done):
    jid = done["job"]["id"]
    n = len(api.get(f"/jobs/{jid}/snapshots").json()["snapshots"])
    assert n >= 3

    def section_ticks(k: int) -> list:
        svg = api.get(f"/jobs/{jid}/snapshots/{k}.svg").text
        labels = re.findall(r"<text[^>]*>([^<]*)</text>", svg)
        return [t for t in labels if re.fullmatch(r"[−-]?\d+(\.\d+)?", t.strip())]
    first, last = section_ticks(0), section_ticks(n - 1)
    assert first and first == last


def test_the_result_file_carries_units_its_date_and_the_engine_version(api, done):
    path = api.app.state.store.get(done["job"]["id"])["result_path"]
    with h5py.File(path) as f:
        assert f.attrs["engine_version"] == engine.__version__
        assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00", f.attrs["created"])
        units = {}
        f.visititems(lambda name, o: units.__setitem__(name, o.attrs.get("units"))
                     if isinstance(o, h5py.Dataset) else None)
        assert None not in units.values(), [k for k, v in units.items() if v is None]
        assert units["history/time"] == "s" and units["history/velocity"] == "m/s"
        assert units["history/contact_force"] == "N" and units["history/elastic"] == "J"
        assert units["snapshots/0/position"] == "m" and units["snapshots/0/damage"] == "-"
        assert f["plate/snapshots/0/velocity"].attrs["units"] == "m/s"  # through a link or a copy
