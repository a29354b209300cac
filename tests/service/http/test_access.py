"""Admission, access and input rules against real `pdimpact serve` processes (uvicorn, SQLite) on
127.0.0.1, with no workers so accepted jobs stay queued.

Two servers per module: `capped` takes its host and port from PDIMPACT_HOST/PDIMPACT_PORT (no
flags) and small queue caps from PDIMPACT_MAX_QUEUED(_PER_CLIENT); `guarded` has PDIMPACT_TOKEN
and PDIMPACT_ALLOWED_HOSTS. Other clients than 127.0.0.1 are 127.0.0.2 and 127.0.0.3 (loopback
source addresses), so the per-client cap is seen on real remote addresses.
"""
from __future__ import annotations

import json

import httpx
import pytest
from svc_helpers import WRITE_HEADERS, LiveServer, assert_problem, tiny

TOKEN = "s3cret-token-for-tests"
JSON = {"content-type": "application/json"}
AUTH = {**JSON, "authorization": f"Bearer {TOKEN}"}


def start(tmp_path_factory, name: str, **kw) -> LiveServer:
    base = tmp_path_factory.mktemp(name)
    env = {"PDIMPACT_WARM": "0", **kw.pop("env", {})}
    return LiveServer(base / "data", 0, base / "server.log", env=env, **kw).start()


@pytest.fixture(scope="module")
def capped(tmp_path_factory):
    s = start(tmp_path_factory, "capped", flags=False,
              env={"PDIMPACT_MAX_QUEUED": "6", "PDIMPACT_MAX_QUEUED_PER_CLIENT": "4"})
    yield s
    s.stop()
    s.client.close()


@pytest.fixture(scope="module")
def guarded(tmp_path_factory):
    s = start(tmp_path_factory, "guarded", env={"PDIMPACT_TOKEN": TOKEN,
                                                "PDIMPACT_ALLOWED_HOSTS": "127.0.0.1, lab.example"})
    yield s
    s.stop()
    s.client.close()


def client_from(server: LiveServer, address: str) -> httpx.Client:
    """A client whose connections come from another loopback address (another remote address)."""
    return httpx.Client(base_url=server.url, timeout=30.0, transport=httpx.HTTPTransport(local_address=address),
                        headers=WRITE_HEADERS)


def post(client, body, headers=JSON):
    return client.post("/jobs", content=json.dumps(body), headers=headers)


# -- PDIMPACT_HOST / PDIMPACT_PORT -------------------------------------------------------------

def test_host_and_port_come_from_the_environment(capped):
    assert capped.flags is False  # started without --host/--port
    r = httpx.get(f"http://127.0.0.1:{capped.port}/health", timeout=10)
    assert r.status_code == 200 and r.json()["status"] == "ok"
    assert f"http://127.0.0.1:{capped.port}/" in capped.log()


# -- admission: PDIMPACT_MAX_QUEUED and PDIMPACT_MAX_QUEUED_PER_CLIENT -------------------------

def test_queue_caps_answer_429_with_retry_after(capped):
    one, two, three = (client_from(capped, a) for a in ("127.0.0.1", "127.0.0.2", "127.0.0.3"))
    try:
        ids = [post(one, tiny(v=100 + i)).json()["id"] for i in range(4)]  # one's cap is 4
        r = post(one, tiny(v=110))
        p = assert_problem(r, 429)
        assert p["type"].endswith(":queue-full") and "this client's" in p["detail"] and p["limit"] == 4
        assert int(r.headers["retry-after"]) > 0
        assert [post(two, tiny(v=120 + i)).status_code for i in range(2)] == [202, 202]  # 6 queued: the cap
        p = assert_problem(post(three, tiny(v=130)), 429)
        assert "the service's" in p["detail"] and p["limit"] == 6 and p["queued"] == 6
        # a cancelled job leaves the queue: one place frees, but an ensemble of 2 queues 2 members
        assert one.post(f"/jobs/{ids[0]}/cancel").status_code == 200
        p = assert_problem(post(three, tiny(v=131, ensemble=2)), 429)
        assert "adds 2" in p["detail"]
        assert post(three, tiny(v=132)).status_code == 202
        # an ensemble bigger than a cap can never be admitted: 422 naming the field, not 429
        p = assert_problem(post(three, tiny(v=133, ensemble=5)), 422)
        assert p["errors"][0]["field"] == "ensemble" and "4" in p["detail"]
        health = capped.client.get("/health").json()
        assert health["queue"]["queued"] == 6
        assert health["admission"] == {"max_queued": 6, "max_queued_per_client": 4, "queued": 6}
        assert health["access"]["token_required"] is False
    finally:
        for c in (one, two, three):
            c.close()


# -- PDIMPACT_TOKEN ---------------------------------------------------------------------------

def test_writes_need_the_token_and_reads_stay_open(guarded):
    c = guarded.client
    access = c.get("/health").json()["access"]
    assert access == {"token_required": True, "allowed_hosts": ["127.0.0.1", "lab.example"]}
    assert TOKEN not in c.get("/health").text
    for headers in (JSON, {**JSON, "authorization": "Bearer wrong-token"}, {**JSON, "authorization": TOKEN},
                    {**JSON, "authorization": f"Basic {TOKEN}"}):
        r = post(c, tiny(v=140), headers)
        p = assert_problem(r, 401)
        assert r.headers["www-authenticate"].startswith("Bearer"), r.headers
        assert TOKEN not in r.text
    r = post(c, tiny(v=140), AUTH)
    assert r.status_code == 202, r.text
    jid = r.json()["id"]
    for path in ("/jobs", f"/jobs/{jid}", "/health", "/", "/openapi.json"):
        assert c.get(path).status_code == 200, path
    p = assert_problem(c.post(f"/jobs/{jid}/cancel"), 401)
    assert p["type"].endswith(":unauthorized")
    assert_problem(c.delete(f"/jobs/{jid}"), 401)
    assert c.get(f"/jobs/{jid}").json()["status"] == "queued"  # untouched
    assert c.post(f"/jobs/{jid}/cancel", headers={"authorization": f"bearer {TOKEN}"}).status_code == 200
    assert c.delete(f"/jobs/{jid}", headers=AUTH).status_code == 204


# -- PDIMPACT_ALLOWED_HOSTS and the default allow-list ----------------------------------------

@pytest.mark.parametrize("host, ok", [("evil.example", False), ("evil.example:{port}", False),
                                      ("lab.example", True), ("LAB.example:{port}", True),
                                      ("127.0.0.1:{port}", True), ("localhost:{port}", False)])
def test_the_host_allow_list_from_the_environment(guarded, host, ok):
    r = guarded.client.get("/health", headers={"host": host.format(port=guarded.port)})
    if ok:
        assert r.status_code == 200
    else:
        p = assert_problem(r, 400)
        assert p["type"].endswith(":host-not-allowed") and "PDIMPACT_ALLOWED_HOSTS" in p["detail"]


@pytest.mark.parametrize("host, ok", [("evil.example", False), ("127.0.0.1.evil.example", False),
                                      ("localhost:{port}", True), ("[::1]:{port}", True),
                                      ("127.0.0.1", True)])
def test_the_default_host_allow_list(capped, host, ok):
    r = capped.client.get("/jobs", headers={"host": host.format(port=capped.port)})
    assert r.status_code == (200 if ok else 400), r.text
    if not ok:  # a rebinding page cannot write either
        assert_problem(post(capped.client, tiny(v=150), {**JSON, "host": host}), 400)


# -- JSON only on POST: no cross-site form posts ----------------------------------------------

@pytest.mark.parametrize("media", ["application/x-www-form-urlencoded", "multipart/form-data; boundary=x",
                                   "text/plain"])
def test_form_posts_are_415(guarded, media):
    jid = post(guarded.client, tiny(v=160), AUTH).json()["id"]
    r = guarded.client.post(f"/jobs/{jid}/cancel", content=b"a=1", headers={**AUTH, "content-type": media})
    assert_problem(r, 415)
    r = guarded.client.post("/jobs", content=json.dumps(tiny(v=161)), headers={**AUTH, "content-type": media})
    assert_problem(r, 415)
    assert guarded.client.get(f"/jobs/{jid}").json()["status"] == "queued"
    r = guarded.client.post(f"/jobs/{jid}/cancel", content=b"x", headers={"authorization": AUTH["authorization"]})
    assert_problem(r, 415)  # a body without a content type
    assert guarded.client.post(f"/jobs/{jid}/cancel", content=b"{}", headers=AUTH).status_code == 200  # JSON


# -- input: nulls, coercion, bounds -----------------------------------------------------------

@pytest.mark.parametrize("body, field", [
    ({"nose": None}, "nose"), ({"impact_velocity": None}, "impact_velocity"), ({"preset": None}, "preset"),
    ({"ensemble": None}, "ensemble"), ({"plate": None}, "plate"),
    ({"impact_velocity": True}, "impact_velocity"), ({"impact_velocity": "100"}, "impact_velocity"),
    ({"ensemble": True}, "ensemble"), ({"ensemble": "4"}, "ensemble"),
    ({"plate": {"thickness": "0.001"}}, "plate.thickness"), ({"plate": {"thickness": None}}, "plate.thickness"),
    ({"projectile": {"impact_velocity": True}}, "projectile.impact_velocity"),
    ({"numerics": {"snapshots": "6"}}, "numerics.snapshots"),
    ({"numerics": {"volume_correction": 1}}, "numerics.volume_correction"),
])
def test_nulls_and_coercions_are_422_naming_the_field(guarded, body, field):
    p = assert_problem(post(guarded.client, {"nose": "conical", "impact_velocity": 150, "preset": "tiny", **body},
                            AUTH), 422)
    assert p["type"].endswith(":invalid-scene")
    assert any(e["field"] == field for e in p["errors"]), p
    assert field in p["detail"]
    if None in body.values() or None in [v for s in body.values() if isinstance(s, dict) for v in s.values()]:
        assert "null" in p["detail"]


def test_a_nullable_engine_field_still_takes_null(guarded):
    r = post(guarded.client, tiny(v=170, numerics={"dt": None, "end_time": None}), AUTH)
    assert r.status_code == 202, r.text


@pytest.mark.parametrize("query", ["offset=9223372036854775808", "offset=1000000001", "limit=9223372036854775808",
                                   "offset=true", "limit=1e3"])
def test_big_or_odd_query_numbers_are_422(guarded, query):
    p = assert_problem(guarded.client.get(f"/jobs?{query}"), 422)
    assert query.split("=")[0] in p["detail"]


@pytest.mark.parametrize("index", ["%C2%B2", "%D9%A3", "9" * 5000, "-1", "1e3", "%20"])
def test_odd_snapshot_indices_are_404(guarded, index):
    jid = post(guarded.client, tiny(v=180), AUTH).json()["id"]
    p = assert_problem(guarded.client.get(f"/jobs/{jid}/snapshots/{index}.png"), 404)
    assert p["type"].endswith(":snapshot-not-found")


# -- HEAD, OPTIONS, Allow ----------------------------------------------------------------------

def test_head_is_get_without_a_body(guarded):
    c = guarded.client
    jid = post(c, tiny(v=190), AUTH).json()["id"]
    for path in (f"/jobs/{jid}", "/jobs", "/health", "/", "/static/lab.js", "/openapi.json"):
        g, h = c.get(path), c.head(path)
        assert h.status_code == 200 and h.content == b"", path
        assert h.headers["content-type"] == g.headers["content-type"], path
        if path != "/health" and path != "/jobs":  # these two change between the requests (timestamps)
            assert h.headers.get("content-length") == g.headers.get("content-length"), path
    h = c.head(f"/jobs/{jid}/events")  # a stream: the headers, then the end
    assert h.status_code == 200 and h.headers["content-type"].startswith("text/event-stream")
    assert c.head("/jobs/0123456789abcdef").status_code == 404
    assert c.head("/jobs/0123456789abcdef").content == b""


@pytest.mark.parametrize("path, allow", [
    ("/jobs", "GET, HEAD, OPTIONS, POST"),
    ("/jobs/0123456789abcdef", "DELETE, GET, HEAD, OPTIONS"),
    ("/jobs/0123456789abcdef/cancel", "OPTIONS, POST"),
    ("/jobs/0123456789abcdef/snapshots/0.png", "GET, HEAD, OPTIONS"),
    ("/health", "GET, HEAD, OPTIONS"),
    ("/static/lab.js", "GET, HEAD, OPTIONS"),
])
def test_options_and_405_carry_the_real_allow(guarded, path, allow):
    r = guarded.client.options(path)
    assert r.status_code == 204 and r.headers["allow"] == allow and r.content == b""
    assert "access-control-allow-origin" not in r.headers  # no CORS: cross-site scripts stay out
    r = guarded.client.request("PATCH", path, content=b"{}", headers=AUTH)
    assert_problem(r, 405)
    assert r.headers["allow"] == allow


def test_options_on_no_route_is_404(guarded):
    assert_problem(guarded.client.options("/no/such/route"), 404)


# -- admission under concurrent posts (runs last: it fills the guarded server's per-client share) --

def test_concurrent_posts_never_pass_the_default_per_client_cap(guarded):
    from concurrent.futures import ThreadPoolExecutor

    before = guarded.client.get("/health").json()["queue"]["queued"]
    assert before < 20  # the default PDIMPACT_MAX_QUEUED_PER_CLIENT, all of this module's clients being 127.0.0.1

    def one(i):
        with httpx.Client(base_url=guarded.url, timeout=60.0) as c:
            return post(c, tiny(v=200 + i), AUTH)

    with ThreadPoolExecutor(16) as pool:
        answers = list(pool.map(one, range(40)))
    codes = sorted(r.status_code for r in answers)
    assert set(codes) == {202, 429} and codes.count(202) == 20 - before, codes
    assert all("retry-after" in r.headers for r in answers if r.status_code == 429)
    assert guarded.client.get("/health").json()["queue"]["queued"] == 20
