"""GET /jobs/{id}/history.csv: every history column of the HDF5 file with its unit, the same numbers
as the JSON time series, and the result routes' answers for missing, unfinished and corrupt jobs."""
from __future__ import annotations

import csv
import io
import os

import h5py
import numpy as np
from svc_helpers import assert_problem, tiny, wait_status

from engine.columns import HISTORY, HISTORY_FIELDS, HISTORY_UNITS
from service.http.routes.exports import column_order, history_csv


def submit(client, body) -> dict:
    r = client.post("/jobs", json=body)
    assert r.status_code == 202, r.text
    return r.json()


def read_csv(text: str) -> tuple[list, list]:
    rows = list(csv.reader(io.StringIO(text)))
    return rows[0], [[float(x) for x in row] for row in rows[1:]]


def test_the_csv_header_is_the_engine_s_table_in_its_order():
    # the names and units are engine.columns', not a copy: contact_points is a count, "[1]"
    history = {k: np.arange(3.0) for k in reversed(HISTORY_FIELDS)} | {"extra": np.zeros(3)}
    header = history_csv(history).splitlines()[0].split(",")
    assert header == [f"{c.name} [{c.unit}]" for c in HISTORY] + ["extra [?]"]
    assert "contact_points [1]" in header and "balance_error [-]" in header


def test_history_csv_holds_every_column_with_units_and_the_json_numbers(api):
    job = wait_status(api, submit(api, tiny("blunt", 141.0))["id"], ("succeeded", "failed"))
    assert job["status"] == "succeeded", job
    r = api.get(f"/jobs/{job['id']}/history.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert f'{job["id"]}-history.csv' in r.headers["content-disposition"]
    header, rows = read_csv(r.text)
    with h5py.File(api.app.state.store.get(job["id"])["result_path"], "r") as f:
        stored = {k: f["history"][k][()] for k in f["history"]}
    names = column_order(stored)
    assert header == [f"{k} [{HISTORY_UNITS[k]}]" for k in names]
    assert header[:3] == ["time [s]", "tip_z [m]", "velocity [m/s]"]
    assert len(rows) == len(stored["time"]) > 10 and all(len(row) == len(names) for row in rows)
    for j, k in enumerate(names):  # exact: the CSV writes shortest round-trip floats
        assert [row[j] for row in rows] == stored[k].tolist(), k
    series = api.get(f"/jobs/{job['id']}/velocity").json()
    assert [row[names.index("velocity")] for row in rows] == series["velocity"]
    assert [row[names.index("plastic")] for row in rows] == series["energies"]["plastic"]


def test_history_csv_answers_like_the_other_result_routes(bare):
    assert_problem(bare.get("/jobs/0123456789abcdef/history.csv"), 404)
    assert_problem(bare.get("/jobs/not-an-id/history.csv"), 404)
    queued = submit(bare, tiny("conical", 133.0))  # no workers: it stays queued
    body = assert_problem(bare.get(f"/jobs/{queued['id']}/history.csv"), 409)
    assert body["type"].endswith(":job-not-succeeded") and body["job_status"] == "queued"
    ensemble = submit(bare, {**tiny("conical", 134.0), "ensemble": 2})
    body = assert_problem(bare.get(f"/jobs/{ensemble['id']}/history.csv"), 409)
    assert body["type"].endswith(":ensemble-has-no-fields")


def test_a_corrupt_result_is_not_served_as_csv(api):
    job = wait_status(api, submit(api, tiny("hemispherical", 142.0))["id"], ("succeeded", "failed"))
    assert job["status"] == "succeeded", job
    path = api.app.state.store.get(job["id"])["result_path"]
    os.truncate(path, os.path.getsize(path) // 2)
    body = assert_problem(api.get(f"/jobs/{job['id']}/history.csv"), 410)
    assert body["type"].endswith(":result-corrupt") and job["id"] in body["detail"]
