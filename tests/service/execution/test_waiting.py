"""`waiting_for` of a queued job, with the local pool: the warm-up, no workers, busy workers, and
null once the job runs or ends. Real app, real SQLite, real worker process and warm-up subprocess."""
from __future__ import annotations

from fastapi.testclient import TestClient
from svc_helpers import JOB_S, STARTUP_S, WRITE_HEADERS, long_job, make_settings, tiny, wait_status, wait_until

from service.http.app import create_app


def test_a_job_posted_during_the_warm_up_says_it_waits_for_the_compile(tmp_path):
    app = create_app(make_settings(tmp_path / "data", workers=1, warm=True))
    with TestClient(app, raise_server_exceptions=False, headers=WRITE_HEADERS) as c:
        posted = c.post("/jobs", json=tiny("conical", 131.0)).json()
        state_after = c.get("/health").json()["workers"]["state"]
        # the warm-up subprocess needs seconds (interpreter, numba, one simulation): still warming
        assert state_after == "warming", state_after
        assert posted["status"] == "queued"
        assert posted["waiting_for"] == "the service is compiling its kernels (first start, about 30-60 s)"
        assert c.get(f"/jobs/{posted['id']}").json()["waiting_for"] == posted["waiting_for"]
        listed = c.get("/jobs").json()["jobs"][0]
        assert listed["id"] == posted["id"] and listed["waiting_for"] == posted["waiting_for"]
        job = wait_status(c, posted["id"], ("succeeded", "failed"), timeout=STARTUP_S + JOB_S)
        assert job["status"] == "succeeded" and job["waiting_for"] is None


def test_busy_workers_and_no_workers(tmp_path):
    app = create_app(make_settings(tmp_path / "data", workers=1))
    with TestClient(app, raise_server_exceptions=False, headers=WRITE_HEADERS) as c:
        wait_until(lambda: c.get("/health").json()["workers"]["state"] == "running", STARTUP_S, "the worker")
        first = c.post("/jobs", json=long_job(132.0)).json()["id"]
        wait_status(c, first, ("running",))
        second = c.post("/jobs", json=tiny("blunt", 133.0)).json()
        assert second["waiting_for"] == "all 1 worker(s) are running jobs; it starts when one is free"
        assert c.get(f"/jobs/{first}").json()["waiting_for"] is None  # running: nothing to wait for
        c.post(f"/jobs/{first}/cancel")
        assert wait_status(c, second["id"], ("succeeded", "failed"))["status"] == "succeeded"
    app = create_app(make_settings(tmp_path / "data2", workers=0))
    with TestClient(app, raise_server_exceptions=False, headers=WRITE_HEADERS) as c:
        job = c.post("/jobs", json=tiny("blunt", 134.0)).json()
        assert "runs no workers" in job["waiting_for"] and "PDIMPACT_WORKERS=0" in job["waiting_for"]
