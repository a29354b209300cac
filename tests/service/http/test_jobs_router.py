"""The jobs router alone, on a minimal app over a real SQLite store in a tmp folder: no worker
pool, no other routes. Shows that a route module can be tested without create_app."""
from __future__ import annotations

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from svc_helpers import WRITE_HEADERS, assert_problem, make_settings, tiny

from service.http import errors
from service.http.routes import jobs
from service.jobs.store import Store


@pytest.fixture
def client(tmp_path):
    settings = make_settings(tmp_path / "data", workers=0)
    settings.results_dir.mkdir(parents=True)
    app = FastAPI()
    app.state.settings, app.state.store = settings, Store(settings.db_path).init()
    errors.install(app)
    app.include_router(jobs.router)
    with TestClient(app, raise_server_exceptions=False, headers=WRITE_HEADERS) as c:
        yield c
    app.state.store.close()


def test_submit_list_cancel_delete(client):
    r = client.post("/jobs", json=tiny(v=123), headers={"Idempotency-Key": "k1"})
    assert r.status_code == 202 and r.headers["location"] == f"/jobs/{r.json()['id']}"
    job = r.json()
    assert job["status"] == "queued" and job["impact_velocity"] == 123
    assert client.app.state.store.get(job["id"])["status"] == "queued"  # recorded in SQLite

    again = client.post("/jobs", json=tiny(v=123), headers={"Idempotency-Key": "k1"})
    assert again.status_code == 202 and again.headers["idempotent-replayed"] == "true"
    assert again.json()["id"] == job["id"]

    listed = client.get("/jobs").json()
    assert listed["total"] == 1 and [j["id"] for j in listed["jobs"]] == [job["id"]]
    assert "scene" not in listed["jobs"][0] and client.get(f"/jobs/{job['id']}").json()["scene"]

    p = assert_problem(client.delete(f"/jobs/{job['id']}"), 409)
    assert p["type"].endswith(":job-active") and p["job_status"] == "queued"
    r = client.post(f"/jobs/{job['id']}/cancel")  # queued: cancelled at once
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    assert client.delete(f"/jobs/{job['id']}").status_code == 204
    assert_problem(client.get(f"/jobs/{job['id']}"), 404)

