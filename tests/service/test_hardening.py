"""Issue 21 against real `pdimpact serve` processes on 127.0.0.1 (uvicorn, worker processes, SQLite,
a real tmpfs, real signals, raw sockets for the server layers). No mocks.

- a job is never run to be thrown away: a nearly full data folder keeps jobs queued (waiting_for,
  /health degraded) until their result fits, and a write that still runs out of room puts the job
  back uncounted; every job then succeeds exactly once;
- groups are whole: ensemble members are cancelled and deleted only with their group;
- X-Forwarded-For is believed only from PDIMPACT_FORWARDED_ALLOW_IPS;
- a flipped chunk or attribute of a result file answers 410 on the route that reads it;
- helper processes end when the server is SIGKILLed;
- the smaller edges: write header, duplicate keys, paths in details, problem+json from the
  server layers, Range units, frame headers, an impact too slow to matter.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import sqlite3
import struct
import subprocess
import sys
import time

import h5py
import httpx
import pytest
from svc_helpers import JOB_S, assert_problem, causes, fill, long_job, tiny, wait_status, wait_until

BIG = {"numerics": {"snapshots": 10}}  # ~3 MB of HDF5 on a tiny plate; its estimate is ~5 MB
MIN_FREE = 256 * 1024


def submit(client, body) -> dict:
    r = client.post("/jobs", json=body)
    assert r.status_code == 202, r.text
    return r.json()


def db(server) -> sqlite3.Connection:
    return sqlite3.connect(server.data / "jobs.sqlite")




def claims(server, job_id: str) -> int:
    return server.events(job_id).count("claimed")


# -- 1. a job is never run to be thrown away ---------------------------------------------------
def _need(body: dict) -> int:
    from service.intake.limits import result_bytes
    from service.intake.scene_request import build_scene
    return result_bytes(build_scene(body)[0])


def test_full_disk_keeps_jobs_queued_until_their_result_fits(small_disk, live):
    server = live(workers=1, data=small_disk, env={"PDIMPACT_MIN_FREE_BYTES": str(MIN_FREE)})
    c = server.client
    first = wait_status(c, submit(c, tiny("conical", 131.0, **BIG))["id"], ("succeeded", "failed"))
    assert first["status"] == "succeeded", first
    need, path = db(server).execute("SELECT need_bytes, result_path FROM jobs WHERE id = ?", [first["id"]]).fetchone()
    assert need == _need(tiny("conical", 131.0, **BIG)) >= os.path.getsize(path)  # the estimate bounds the file

    # above the minimum, below what a result needs: accepted, but nothing is claimed
    bodies = [tiny("conical", v) for v in (132.0, 133.0, 134.0)]
    filler = fill(small_disk, leave=MIN_FREE + _need(bodies[0]) // 2)
    ids = [submit(c, b)["id"] for b in bodies]
    wait_until(lambda: "no-room-for-results" in causes(c), 10, "/health to report no room for results")
    health = c.get("/health").json()
    assert health["status"] == "degraded", health
    job = c.get(f"/jobs/{ids[0]}").json()
    assert job["status"] == "queued" and "its result needs about" in job["waiting_for"], job
    time.sleep(1.0)  # several poll rounds of the worker: still nothing claimed
    assert all(claims(server, j) == 0 for j in ids), [server.events(j) for j in ids]

    # space comes back: every job runs once and succeeds
    filler.unlink()
    for j in ids:
        done = wait_status(c, j, ("succeeded", "failed"))
        assert done["status"] == "succeeded" and done["attempts"] == 1, done
        assert claims(server, j) == 1, server.events(j)
    assert "no-room-for-results" not in causes(c)


def test_a_write_without_room_puts_the_job_back_uncounted(small_disk, live):
    server = live(workers=1, data=small_disk, env={"PDIMPACT_MIN_FREE_BYTES": str(MIN_FREE)})
    c = server.client
    job = submit(c, long_job(141.0))
    wait_until(lambda: c.get(f"/jobs/{job['id']}").json()["status"] == "running", JOB_S, "the job to start")
    # the disk fills while it runs (another program): room for the database to grow (its
    # heartbeats), not for the result (~2.6 MB): the write finds no room
    filler = fill(small_disk, leave=MIN_FREE + 2**20)
    wait_until(lambda: "released" in server.events(job["id"]), JOB_S, "the job to be put back")
    back = c.get(f"/jobs/{job['id']}").json()
    assert back["status"] == "queued" and back["error"] is None and back["attempts"] == 0, back
    # it waits for room: for its result, or (the database's write-ahead log grew into the megabyte
    # left, as it can on a busy machine) for the minimum free space; either way it is not claimed
    wf = back["waiting_for"]
    assert "its result needs about" in wf or "below PDIMPACT_MIN_FREE_BYTES" in wf, back
    assert "failed" not in server.events(job["id"])
    filler.unlink()
    done = wait_status(c, job["id"], ("succeeded", "failed"))
    assert done["status"] == "succeeded" and done["attempts"] == 1, done
    assert server.events(job["id"]).count("claimed") == 2  # run twice, counted once, never failed


# -- 2. groups are whole -----------------------------------------------------------------------
def test_ensemble_members_go_only_with_their_group(live, tmp_path):
    server = live(workers=1)
    c = server.client
    group = submit(c, {**tiny("conical", 151.0), "ensemble": 2})
    done = wait_status(c, group["id"], ("succeeded", "failed"), timeout=2 * JOB_S)
    assert done["status"] == "succeeded", done
    member = done["ensemble_members"][0]["id"]
    for r in (c.delete(f"/jobs/{member}"), c.post(f"/jobs/{member}/cancel")):
        body = assert_problem(r, 409)
        assert body["type"].endswith(":job-in-group") and body["group"] == group["id"], body
        assert group["id"] in body["detail"], body
    again = c.get(f"/jobs/{group['id']}").json()
    assert again["result"] == done["result"] and again["status"] == "succeeded", again
    assert c.get(f"/jobs/{member}").status_code == 200
    # a group whose members an older version deleted one by one: gone at the next start
    with db(server) as conn:
        conn.execute("INSERT INTO jobs (id, status, scene, scene_hash, created_at, kind, members) "
                     "VALUES ('00000000000000aa', 'queued', '{}', 'x', 0, 'ensemble', ?)",
                     [json.dumps(["00000000000000ab", "00000000000000ac"])])
    assert c.get("/jobs/00000000000000aa").status_code == 200
    assert c.delete(f"/jobs/{group['id']}").status_code == 204
    assert c.get(f"/jobs/{member}").status_code == 404
    server.stop()
    restarted = live(workers=0, data=server.data)
    assert_problem(restarted.client.get("/jobs/00000000000000aa"), 404)


# -- 3. forwarded headers ----------------------------------------------------------------------
def _client_of(server, job_id: str) -> str:
    return db(server).execute("SELECT client FROM jobs WHERE id = ?", [job_id]).fetchone()[0]


def test_forwarded_for_is_believed_only_from_named_proxies(live):
    spoof = [{"X-Forwarded-For": "10.9.9.9"}, {"X-Forwarded-For": "not-an-ip"},
             {"X-Forwarded-For": "10.9.9.9, 127.0.0.1"}, {"Forwarded": "for=10.9.9.9"}]
    plain = live(workers=0, env={"PDIMPACT_WARM": "0", "PDIMPACT_MAX_QUEUED_PER_CLIENT": "2"})
    got = [_client_of(plain, plain.client.post("/jobs", json=tiny("conical", 160.0 + i), headers=h).json()["id"])
           for i, h in enumerate(spoof[:2])]
    assert got == ["127.0.0.1", "127.0.0.1"], got
    r = plain.client.post("/jobs", json=tiny("conical", 170.0), headers=spoof[0])
    assert_problem(r, 429)  # the cap holds: the header changed nothing

    proxied = live(workers=0, env={"PDIMPACT_WARM": "0", "PDIMPACT_FORWARDED_ALLOW_IPS": "127.0.0.1"})
    got = [_client_of(proxied, proxied.client.post("/jobs", json=tiny("conical", 180.0 + i), headers=h).json()["id"])
           for i, h in enumerate(spoof)]
    # a trusted proxy's address is believed; garbage counts as the proxy; Forwarded is not read
    assert got == ["10.9.9.9", "127.0.0.1", "10.9.9.9", "127.0.0.1"], got


def test_a_bad_forwarded_allow_ips_is_refused_at_start(tmp_path):
    from svc_helpers import ROOT
    r = subprocess.run([sys.executable, "-m", "pdimpact.cli", "serve", "--data", str(tmp_path / "d"),
                        "--forwarded-allow-ips", "10.0.0.1,lab.example"], cwd=ROOT, capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert r.returncode == 2 and "FORWARDED_ALLOW_IPS" in r.stderr and "lab.example" in r.stderr, r.stderr


# -- 4. integrity of every read ----------------------------------------------------------------
def _flip(path, offset: int) -> None:
    with open(path, "r+b") as f:
        f.seek(offset)
        b = f.read(1)
        f.seek(offset)
        f.write(bytes([b[0] ^ 0x10]))


def _read_everything(path) -> None:
    def visit(name, obj):
        dict(obj.attrs)
        if isinstance(obj, h5py.Dataset):
            obj[()]
    with h5py.File(path, "r") as f:
        dict(f.attrs)
        f.visititems(visit)


def test_a_flipped_chunk_or_attribute_answers_410(live, tmp_path):
    server = live(workers=1)
    c = server.client
    jobs = [wait_status(c, submit(c, tiny("conical", v))["id"], ("succeeded", "failed")) for v in (121.0, 122.0)]
    assert all(j["status"] == "succeeded" for j in jobs), jobs
    paths = [db(server).execute("SELECT result_path FROM jobs WHERE id = ?", [j["id"]]).fetchone()[0] for j in jobs]
    with h5py.File(paths[0], "r") as f:  # every dataset is checksummed, chunk by chunk
        names = []
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        assert names and all(f[n].fletcher32 for n in names), [n for n in names if not f[n].fletcher32]
        offset = f["history/velocity"].id.get_chunk_info(0).byte_offset
        t1 = float(f["snapshots/1"].attrs["time"])
    _flip(paths[0], offset + 5)
    for route in ("velocity", "history.csv", "velocity.png", "energy.svg"):
        with db(server) as conn:  # each route finds the damage itself, not through an earlier route's mark
            conn.execute("UPDATE jobs SET result_corrupt = NULL")
        body = assert_problem(c.get(f"/jobs/{jobs[0]['id']}/{route}"), 410)
        assert body["type"].endswith(":result-corrupt") and str(server.data) not in body["detail"], body
    # a snapshot's time: every place its bytes sit in the file (its attributes, /plate/time), one at a
    # time, either fails to read or leaves every time right: never a wrong time
    from engine.io.hdf5 import snapshot_times
    raw = open(paths[1], "rb").read()
    times = snapshot_times(paths[1])
    spots = [i for i in range(len(raw) - 7) if raw[i:i + 8] == struct.pack("<d", t1)]
    assert len(spots) >= 2, spots
    attribute_spots = []
    for i in spots:
        copy = tmp_path / f"flip-{i}.h5"
        copy.write_bytes(raw)
        _flip(copy, i + 3)
        try:
            assert snapshot_times(copy) == times
        except (OSError, KeyError, RuntimeError):
            attribute_spots.append(i)
            continue
        with pytest.raises((OSError, KeyError, RuntimeError)):  # elsewhere (/plate): a read of it fails
            _read_everything(copy)
    assert attribute_spots, spots
    _flip(paths[1], attribute_spots[0] + 3)
    body = assert_problem(c.get(f"/jobs/{jobs[1]['id']}/snapshots"), 410)
    assert body["type"].endswith(":result-corrupt"), body


# -- 5. no orphans -----------------------------------------------------------------------------
def _descendants(pid: int) -> set:
    """Every process below pid (from /proc's parent links)."""
    parents = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    parents[int(d)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    out, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier} - out
        out |= frontier
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_helpers_end_when_the_server_is_sigkilled(live):
    server = live(workers=1)
    c = server.client
    done = wait_status(c, submit(c, tiny("conical", 111.0))["id"], ("succeeded", "failed"))
    assert c.get(f"/jobs/{done['id']}/velocity.png").status_code == 200  # starts the render pool
    helpers = _descendants(server.proc.pid)
    names = {p: open(f"/proc/{p}/cmdline", "rb").read().replace(b"\0", b" ")[:120] for p in helpers}
    assert len(helpers) >= 3, names  # a worker, a render process, the resource tracker
    assert any(b"resource_tracker" in n for n in names.values()), names
    server.proc.send_signal(signal.SIGKILL)
    server.proc.wait(10)
    wait_until(lambda: not any(_alive(p) for p in helpers), 30,
               f"the helpers to end: {[names[p] for p in helpers if _alive(p)]}", interval=0.2)


# -- 6. the smaller edges ----------------------------------------------------------------------
def _raw(server, data: bytes) -> bytes:
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
        s.sendall(data)
        out = b""
        while True:
            chunk = s.recv(65536)
            if not chunk:
                return out
            out += chunk


def test_edges(live):
    server = live(workers=1)
    c = server.client
    bare = httpx.Client(base_url=server.url, timeout=30.0)  # no X-Requested-With
    queued = submit(c, long_job(101.0))
    # writes need the header (or a JSON body, or Authorization): no simple cross-site request
    for r in (bare.post(f"/jobs/{queued['id']}/cancel"), bare.delete(f"/jobs/{queued['id']}")):
        body = assert_problem(r, 400)
        assert body["type"].endswith(":write-header-required") and "X-Requested-With" in body["detail"]
    r = bare.post(f"/jobs/{queued['id']}/cancel", json={})
    assert r.status_code in (200, 202), r.text
    wait_status(c, queued["id"], ("cancelled",))
    assert bare.delete(f"/jobs/{queued['id']}", headers={"X-Requested-With": "curl"}).status_code == 204

    # duplicate keys are refused, naming the key
    r = c.post("/jobs", content=b'{"preset":"standard","preset":"tiny","nose":"conical"}',
               headers={"content-type": "application/json"})
    body = assert_problem(r, 422)
    assert body["errors"][0]["field"] == "preset", body
    # an impact too slow to matter: refused with the field and the range
    body = assert_problem(c.post("/jobs", json=tiny("conical", 1e-320)), 422)
    assert body["errors"][0]["field"] == "impact_velocity" and body["errors"][0]["allowed"]["ge"] > 0, body

    # the page cannot be framed; a Range of an unknown unit is ignored; a bad byte range is a problem
    page = c.get("/")
    assert page.headers["x-frame-options"] == "DENY"
    assert "frame-ancestors 'none'" in page.headers["content-security-policy"]
    done = wait_status(c, submit(c, tiny("conical", 102.0))["id"], ("succeeded", "failed"))
    full = c.get(f"/jobs/{done['id']}/result.h5")
    r = c.get(f"/jobs/{done['id']}/result.h5", headers={"Range": "items=0-5"})
    assert r.status_code == 200 and r.content == full.content
    assert c.get(f"/jobs/{done['id']}/result.h5", headers={"Range": "bytes=0-9"}).status_code == 206
    for rng, status in (("bytes=9-2", 400), ("bytes=99999999-", 416)):
        assert_problem(c.get(f"/jobs/{done['id']}/result.h5", headers={"Range": rng}), status)
    assert_problem(c.get("/static/no-such-file.js"), 404)

    # the server layer's own 400 (h11 cannot parse the request) is problem+json too
    out = _raw(server, b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nBad Header\r\n\r\n")
    head, _, body = out.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 400") and b"application/problem+json" in head, out
    assert json.loads(body)["status"] == 400

    bare.close()


def test_public_details_name_no_absolute_path(tmp_path):
    """What a failed write says (the engine's own ENOSPC message names the folder) reaches a job's
    public error without the data folder's path."""
    import errno

    from service.config import Settings
    from service.http.views import job_view
    from service.results.recording import write_failed

    data = tmp_path / "secret-place" / "data"
    exc = OSError(errno.EIO, f"Input/output error: {data}/results/0123456789abcdef/a1/0123456789abcdef.h5.part")
    problem = write_failed(exc, Settings(data=data), 12345)
    row = {"id": "0123456789abcdef", "status": "failed", "progress": 0, "result": None, "error": problem,
           "simulated_time": 0, "end_time": 1e-3, "cached": False, "cached_from": None, "cancel_requested": False,
           "attempts": 1, "worker": None, "scene": {}, "preset": "tiny", "scene_hash": "x", "engine_version": "x",
           "created_at": 0, "started_at": None, "finished_at": None, "updated_at": 0}
    shown = job_view(row)["error"]["detail"]
    assert "secret-place" not in shown and str(tmp_path) not in shown, shown
    assert "0123456789abcdef.h5.part" in shown and "12345 bytes free" in shown, shown


# -- 1, the code both executors share (service.jobs.queue.claim, service.results.recording.record_result) ---
def _queued(store, job_id: str, need: int | None, t: float) -> None:
    store.insert({"id": job_id, "scene": {}, "scene_hash": job_id, "engine_version": "x", "need_bytes": need,
                  "created_at": t})


def test_claims_take_only_jobs_whose_result_fits_beside_the_running_ones(tmp_path):
    from service.jobs.queue import SPACE_MARGIN
    from service.jobs.store import Store

    store = Store(tmp_path / "jobs.sqlite").init()
    _queued(store, "00000000000000a1", 4_000_000, 1.0)
    _queued(store, "00000000000000a2", 1_000_000, 2.0)
    room = int(4_000_000 * SPACE_MARGIN)
    assert store.claim("w1", 1, 30, room=room - 1)["id"] == "00000000000000a2"  # the big one waits
    assert store.space_blocked(room - 1)["id"] == "00000000000000a1"
    # the running job's result is reserved: the big one no longer fits even in its own room
    assert store.claim("w2", 2, 30, room=room) is None
    assert store.claim("w2", 2, 30, room=room + int(1_000_000 * SPACE_MARGIN))["id"] == "00000000000000a1"
    assert store.space_blocked(0) is None  # nothing queued


def test_the_dask_write_path_without_room_releases_uncounted(small_disk):
    """record_result with the Dask executor's writer (the task's bytes) on a real full tmpfs."""
    from svc_helpers import make_settings

    from service.execution.dask import write_returned
    from service.jobs.store import Store
    from service.results.recording import record_result

    settings = make_settings(small_disk, workers=0, min_free_bytes=MIN_FREE)
    store = Store(settings.db_path).init()
    _queued(store, "00000000000000b1", None, 1.0)  # no estimate (a record from an older version)
    job = store.claim("dask-x:1@w", os.getpid(), 30, room=10**9)
    filler = fill(small_disk, leave=MIN_FREE + 2**20)
    status = record_result(store, job, "dask-x:1@w", settings, {"simulated_time": 0.0},
                           lambda target: write_returned(target, b"\1" * (3 * 2**20)))
    assert status == "queued"
    row = store.get(job["id"])
    assert row["status"] == "queued" and row["attempts"] == 0 and row["error"] is None, row
    assert row["need_bytes"] > 2**20, row  # more than the room it found
    assert [e["kind"] for e in store.events(job["id"])] == ["submitted", "claimed", "released"]
    assert not (settings.results_dir / job["id"]).exists() or not any((settings.results_dir / job["id"]).rglob("*.h5*"))
    assert store.claim("w", 1, 30, room=shutil.disk_usage(small_disk).free - MIN_FREE) is None  # waits
    filler.unlink()
    assert store.claim("w", 1, 30, room=shutil.disk_usage(small_disk).free - MIN_FREE)["id"] == job["id"]
