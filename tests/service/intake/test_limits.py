"""Limits that make every accepted job end in bounded time and memory (the time step's range, the
steps to the cap, the snapshots' memory), and cancellation that takes effect within about a second
whatever the scene, and is never undone by a restart. Real SQLite, real uvicorn and workers."""
from __future__ import annotations

import signal
import time

import pytest
from fastapi.testclient import TestClient
from svc_helpers import JOB_S, assert_problem, make_settings, tiny, wait_status, wait_until

from service.http.app import create_app
from service.jobs.ids import new_job_id
from service.jobs.store import Store

# a tiny-lattice plate 4x wider (~13 k points in the quarter model) at about the smallest time step
# accepted (0.05 x the 8.31e-8 s bound) with 10 history rows: chunks of ~1,600 steps, several
# seconds each on one thread, and the whole run minutes
HUGE_CHUNKS = {"plate": {"span_diameter": 0.08}, "numerics": {"dt": 4.3e-9, "history_points": 10}}


def huge_chunks(v: float) -> dict:
    return tiny("conical", v, **HUGE_CHUNKS)


@pytest.fixture(scope="module")
def limited(tmp_path_factory):
    """No workers; the service defaults for everything but a 100 k-step cap."""
    data = tmp_path_factory.mktemp("limits") / "data"
    settings = make_settings(data, workers=0, max_points=500_000, max_steps=100_000)
    with TestClient(create_app(settings, start_executor=False), raise_server_exceptions=False) as client:
        yield client


def post(client, body):
    return client.post("/jobs", json=body)


@pytest.mark.parametrize("dt", [1e-15, 1e-300, 4.1e-9])
def test_a_time_step_far_under_the_stable_bound_is_422_with_the_range(limited, dt):
    p = assert_problem(post(limited, tiny(numerics={"dt": dt})), 422)
    assert p["type"].endswith(":invalid-scene"), p
    err = p["errors"][0]
    assert err["field"] == "numerics.dt" and "below 0.05 x the stable bound" in p["detail"]
    lo, hi = err["allowed"]["ge"], err["allowed"]["le"]
    assert lo == pytest.approx(0.05 * hi) and hi == pytest.approx(8.31e-8, rel=1e-3)
    assert f"[{lo:.4g}, {hi:.4g}]" in p["detail"]


def test_a_tiny_dt_safety_is_422(limited):
    p = assert_problem(post(limited, tiny(numerics={"dt_safety": 1e-12})), 422)
    assert p["errors"][0]["field"] == "numerics.dt_safety" and p["errors"][0]["allowed"] == {"ge": 0.05, "le": 1.0}


def test_too_many_steps_is_scene_too_large(limited):
    # 1 ms at 5e-9 s: 200,000 steps, over this service's 100,000
    p = assert_problem(post(limited, tiny(numerics={"dt": 5e-9})), 422)
    assert p["type"].endswith(":scene-too-large") and p["title"] == "Scene too large"
    assert p["limit"] == {"max_steps": 100_000, "steps": 200_000}, p
    assert "100,000" in p["detail"] and p["errors"][0]["field"] == "numerics.dt"
    assert post(limited, tiny(numerics={"dt": 2e-8})).status_code == 202  # 50,000 steps


def test_too_much_snapshot_memory_is_scene_too_large(limited):
    # fine: 169,140 points (full model) x 56 bytes x 201 snapshots = 1.9 GB, over the default 512 MiB
    p = assert_problem(post(limited, {"preset": "fine", "numerics": {"snapshots": 200}}), 422)
    assert p["type"].endswith(":scene-too-large")
    assert p["limit"] == {"max_snapshot_bytes": 512 * 2**20, "snapshot_bytes": 201 * 169_140 * 56}, p
    assert p["errors"][0]["field"] == "numerics.snapshots" and "512 MiB" in p["detail"]
    most = p["errors"][0]["allowed"]["le"]
    assert most == 55
    assert post(limited, {"preset": "fine", "numerics": {"snapshots": most}}).status_code == 202


def test_health_lists_the_limits(limited):
    limits = limited.get("/health").json()["limits"]
    assert limits["max_steps"] == 100_000 and limits["max_snapshot_bytes"] == 512 * 2**20
    assert limits["min_dt_fraction"] == 0.05 and limits["max_points"] == 500_000


def test_a_cancel_requested_job_released_at_shutdown_ends_cancelled(tmp_path):
    store = Store(tmp_path / "jobs.sqlite").init()
    jid = new_job_id()
    store.insert({"id": jid, "status": "queued", "scene": {"x": 1}, "scene_hash": jid, "engine_version": "t"})
    store.claim("w", 0, 60.0)
    store.request_cancel(jid)
    assert store.release(jid, "w")
    job = store.get(jid)
    assert job["status"] == "cancelled" and job["finished_at"] and job["worker"] is None
    assert store.claim("w", 0, 60.0) is None


def submit(client, body) -> str:
    r = client.post("/jobs", json=body)
    assert r.status_code == 202, r.text
    return r.json()["id"]


def running_for(client, jid: str, seconds: float) -> None:
    """Wait until the job runs (claimed, past its set-up) and then `seconds` more: inside a chunk."""
    wait_until(lambda: client.get(f"/jobs/{jid}").json()["simulated_time"] > 0, JOB_S, f"{jid} to step")
    time.sleep(seconds)


def test_cancel_inside_a_huge_chunk_takes_effect_before_the_chunk_ends(live):
    server = live(workers=1)
    c = server.client
    jid = submit(c, huge_chunks(151.0))
    nxt = submit(c, tiny("blunt", 161.0))
    running_for(c, jid, 1.5)
    assert c.get(f"/jobs/{jid}").json()["status"] == "running"
    r = c.post(f"/jobs/{jid}/cancel")
    assert r.status_code == 202
    t0 = time.monotonic()
    job = wait_status(c, jid, ("cancelled", "succeeded", "failed"), timeout=10)
    latency = time.monotonic() - t0
    print(f"cancel latency {latency:.2f} s")  # ~0.5 s on an idle machine; a figure, not a bound a busy one keeps
    # cancelled, not succeeded: the cancel reached into the chunk (the poll mechanism itself is
    # tested on a fake clock in tests/engine/test_cancel_polling.py)
    assert job["status"] == "cancelled", (job["status"], latency)
    assert server.events(jid)[-1] == "cancelled"
    assert wait_status(c, nxt, ("succeeded", "failed"), timeout=JOB_S)["status"] == "succeeded"  # the worker goes on


def test_a_job_cancelled_while_running_stays_cancelled_after_a_graceful_restart(live):
    first = live(workers=1)
    jid = submit(first.client, huge_chunks(152.0))
    running_for(first.client, jid, 1.0)
    assert first.client.post(f"/jobs/{jid}/cancel").status_code == 202
    assert first.stop(signal.SIGTERM) in (0, -signal.SIGTERM)  # at once: the worker may see either first
    second = live(workers=1, data=first.data)
    c = second.client
    assert c.get(f"/jobs/{jid}").json()["status"] == "cancelled"
    done = submit(c, tiny("blunt", 162.0))  # the worker is free: it was not handed the cancelled job
    assert wait_status(c, done, ("succeeded", "failed"), timeout=JOB_S)["status"] == "succeeded"
    job = c.get(f"/jobs/{jid}").json()
    kinds = second.events(jid)
    assert job["status"] == "cancelled" and job["result"] is None, job
    assert kinds.count("claimed") == 1 and kinds[-1] == "cancelled" and "requeued" not in kinds, kinds


# a tiny-lattice plate 2 mm thick on a 0.1 m span with an 8 dx horizon: 147 k points, within the
# 500 k-point limit, but ~113 M bonds (773 per point, against 83 on standard), about 10 GB to set up
WIDE_HORIZON = {"plate": {"thickness": 0.002, "span_diameter": 0.1},
                "numerics": {"horizon_factor": 8, "horizon": None, "symmetry": "full"}}


def test_too_many_bonds_is_scene_too_large_naming_the_horizon(limited):
    from engine.scene import SETUP_BYTES_PER_BOND, estimated_bonds
    from service.config import Settings
    from service.intake.scene_request import build_scene

    p = assert_problem(post(limited, tiny("conical", 100.0, **WIDE_HORIZON)), 422)
    assert p["type"].endswith(":scene-too-large"), p
    bonds = estimated_bonds(build_scene(tiny("conical", 100.0, **WIDE_HORIZON))[0])
    assert p["limit"] == {"max_bonds": Settings.max_bonds, "bonds": bonds} and bonds > Settings.max_bonds, p
    err = p["errors"][0]
    assert err["field"] == "numerics.horizon_factor" and err["allowed"] == {"max_bonds": Settings.max_bonds}
    assert f"{bonds * SETUP_BYTES_PER_BOND / 1e9:.1f} GB" in p["detail"] and "100,000,000" in p["detail"]
    # the same plate with the presets' horizon has a tenth of the bonds and is accepted
    narrow = {"plate": WIDE_HORIZON["plate"], "numerics": {"symmetry": "full"}}
    assert post(limited, tiny("conical", 100.0, **narrow)).status_code == 202
    assert limited.get("/health").json()["limits"]["max_bonds"] == Settings.max_bonds


def test_the_estimate_counts_bonds_not_points(limited):
    # the same plate with an 8 dx horizon: 1.2 x the points (a wider clamped ring) but 8.8 x the bonds;
    # the estimate's cost of a step follows the bonds (by 5.5 x: a tiny plate's fixed part per step
    # is about its bonds' part), where counting points gave 1.2 x
    body = tiny("conical", 100.0, plate={"span_diameter": 0.05})
    est = limited.post("/estimate", json=body).json()["estimate"]
    wide = limited.post("/estimate", json={**body, "numerics": {"horizon_factor": 8, "horizon": None}}).json()["estimate"]
    points, bonds = wide["points"] / est["points"], wide["bonds"] / est["bonds"]
    assert points < 1.5 and bonds > 5, (est, wide)
    from engine.scene import SETUP_BYTES_PER_BOND

    assert wide["setup_memory_bytes"] == SETUP_BYTES_PER_BOND * wide["bonds"]
    per_step = (wide["wall_time_s"]["high"] / wide["steps_to_expected_end"]) / \
        (est["wall_time_s"]["high"] / est["steps_to_expected_end"])
    assert per_step > 3 * points, (per_step, points, bonds)
