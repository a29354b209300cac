"""Bad inputs get the right 4xx problem+json (RFC 9457), and the service keeps serving.

No worker runs here: accepted jobs simply stay queued.
"""
from __future__ import annotations

import pytest
from svc_helpers import assert_problem, tiny

JSON = {"content-type": "application/json"}


def post(client, body, headers=JSON, **kw):
    import json
    data = body if isinstance(body, (bytes, str)) else json.dumps(body)
    return client.post("/jobs", content=data, headers=headers, **kw)


@pytest.mark.parametrize("body, field, words", [
    (tiny(v="fast"), "impact_velocity", "valid number"),
    (tiny(nose="flat"), "nose", "hemispherical"),
    (tiny(v=-5), "projectile.impact_velocity", "gt 0"),
    (tiny(v=1e6), "projectile.impact_velocity", "le 1500"),
    (tiny(plate={"thickness": 5}), "plate.thickness", "le 0.02"),
    (tiny(plate={"thickness": "thick"}), "plate.thickness", "valid number"),
    (tiny(material={"poisson_ratio": 0.3}), "material.poisson_ratio", "0.25"),
    (tiny(numerics={"snapshots": 1.5}), "numerics.snapshots", "integer"),
    (tiny(numerics={"dx": 0.0003}), "numerics.dx", "whole layers"),
    (tiny(plate={"colour": "red"}), "plate.colour", "Extra inputs"),
    (tiny(lasers=True), "lasers", "Extra inputs"),
    (tiny(plate=3), "plate", "valid dictionary"),
    (tiny(projectile={"nose": "blunt"}), "nose", "given twice"),
    ({"preset": "huge"}, "preset", "tiny"),
    # a footprint over the clamped rim: both fields named (contact with the clamp is not modelled)
    (tiny(plate={"span_diameter": 0.014}, projectile={"axis_x": 0.005}), "projectile.axis_x", "plate.span_diameter"),
    # an oblique impact: out of range, drifting into the clamp, on a quarter model
    (tiny(projectile={"obliquity_deg": 61}), "projectile.obliquity_deg", "le 60"),
    (tiny(projectile={"obliquity_deg": 30}), "projectile.obliquity_deg", "drifts about"),
    (tiny(plate={"span_diameter": 0.04}, projectile={"obliquity_deg": 30}, numerics={"symmetry": "quarter"}),
     "numerics.symmetry", "projectile.obliquity_deg"),
])
def test_invalid_scenes_name_the_field_and_range(bare, body, field, words):
    p = assert_problem(post(bare, body), 422)
    assert p["type"].endswith("invalid-scene")
    assert field in p["detail"] and words in p["detail"], p
    assert any(e["field"] == field for e in p["errors"]), p["errors"]


def test_body_must_be_an_object(bare):
    p = assert_problem(post(bare, [1, 2]), 422)
    assert "JSON object" in p["detail"]


@pytest.mark.parametrize("raw", [b"{bad", b"", b'{"nose": "conical",}', b'{"impact_velocity": NaN}',
                                 b"[" * 20000 + b"]" * 20000, b"\xff\xfe\x00junk"])
def test_malformed_json_is_400(bare, raw):
    p = assert_problem(post(bare, raw), 400)
    assert "JSON" in p["detail"]


@pytest.mark.parametrize("headers", [{"content-type": "text/plain"},
                                     {"content-type": "application/x-www-form-urlencoded"}, {}])
def test_non_json_content_type_is_415(bare, headers):
    p = assert_problem(post(bare, tiny(), headers=headers), 415)
    assert "application/json" in p["detail"]


def test_huge_bodies_are_413_by_length_and_by_stream(bare):
    big = b'{"nose": "conical", "pad": "' + b"x" * 200_000 + b'"}'
    assert_problem(post(bare, big), 413)

    def chunks():  # no Content-Length: the limit applies while the body streams in
        for _ in range(100):
            yield b" " * 4096
    assert_problem(bare.post("/jobs", content=chunks(), headers=JSON), 413)


def test_service_limits_are_422_with_the_limit(bare):
    # the tiny 20 mm plate at dx = 0.1 mm: 10 layers, ~83 k points in the quarter model > the 50 k test limit
    p = assert_problem(post(bare, tiny(numerics={"dx": 1e-4})), 422)
    assert p["type"].endswith("scene-too-large") and p["limit"]["max_points"] == 50_000
    assert "50,000" in p["detail"] and p["errors"][0]["field"] == "numerics.dx"
    p = assert_problem(post(bare, tiny(numerics={"end_time": 0.003})), 422)
    assert p["limit"] == {"max_end_time": 0.002} and "numerics.end_time" in p["detail"]
    # the engine's own hard limit (2 M points) is reported as an invalid scene with the field
    p = assert_problem(post(bare, {"preset": "standard", "numerics": {"dx": 5e-5, "horizon": None}}), 422)
    assert p["errors"][0]["field"] == "numerics.dx" and "2,000,000" in p["detail"]


@pytest.mark.parametrize("path", [
    "/jobs/0123456789abcdef", "/jobs/nope", "/jobs/..%2F..%2Fetc%2Fpasswd", "/jobs/%2e%2e",
    "/jobs/" + "a" * 3000, "/jobs/0123456789abcdef/residual-velocity", "/jobs/..%2Fjobs.sqlite/result.h5",
    "/jobs/0123456789abcdef/snapshots/0.png", "/jobs/0123456789ABCDEF", "/jobs/%00",
])
def test_unknown_and_path_like_ids_are_404(bare, path):
    r = bare.get(path)
    p = assert_problem(r, 404)
    if "%2F" in path:  # the decoded / splits the id: no route matches
        assert p["type"] == "about:blank" and p["detail"].startswith("no route GET /jobs/"), p
    else:  # the id is only echoed back (at most 64 characters), never resolved to a file
        assert p["type"].endswith(":job-not-found") and len(p["job_id"]) <= 64, p
        assert p["detail"] == f"no job with id {p['job_id']!r}", p
    assert str(bare.app.state.settings.data) not in r.text  # the data folder stays private


def test_unknown_job_for_cancel_and_delete(bare):
    assert_problem(bare.post("/jobs/0123456789abcdef/cancel"), 404)
    assert_problem(bare.delete("/jobs/0123456789abcdef"), 404)


def test_unknown_route_and_wrong_method(bare):
    assert_problem(bare.get("/no/such/route"), 404)
    p = assert_problem(bare.put("/jobs", content=b"{}", headers=JSON), 405)
    assert "PUT" in p["detail"]
    r = bare.delete("/health")
    assert_problem(r, 405)
    assert "GET" in r.headers["allow"]


def test_bad_query_and_header_values(bare):
    assert_problem(bare.get("/jobs?status=exploded"), 422)
    assert_problem(bare.get("/jobs?limit=0"), 422)
    assert_problem(bare.get("/jobs?offset=-1"), 422)
    assert_problem(post(bare, tiny(v=101), headers={**JSON, "Idempotency-Key": "k" * 300}), 422)
    for blank in ("", " ", "  \t "):  # the schema says so too (pattern), so generated clients never send one
        p = assert_problem(post(bare, tiny(v=101), headers={**JSON, "Idempotency-Key": blank}), 422)
        assert p["errors"][0]["field"].lower().endswith("idempotency-key"), p


def test_results_of_a_queued_job_are_409(bare):
    r = post(bare, tiny(v=111))
    assert r.status_code == 202
    jid = r.json()["id"]
    for sub in ("residual-velocity", "velocity", "velocity.png", "velocity.svg", "energy.png", "energy.svg",
                "snapshots", "snapshots/0.png", "snapshots/0.svg", "result.h5", "result.xdmf"):
        p = assert_problem(bare.get(f"/jobs/{jid}/{sub}"), 409)
        assert p["job_status"] == "queued"
    assert_problem(bare.delete(f"/jobs/{jid}"), 409)  # cancel first
    r = bare.post(f"/jobs/{jid}/cancel")
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    assert bare.delete(f"/jobs/{jid}").status_code == 204
    assert_problem(bare.get(f"/jobs/{jid}"), 404)


def test_service_keeps_serving_after_bad_inputs(bare):
    for raw in (b"{", b"[" * 30000, b"\x00" * 70000):
        bare.post("/jobs", content=raw, headers=JSON)
    h = bare.get("/health")
    assert h.status_code == 200 and h.json()["status"] == "ok"
    r = post(bare, tiny(v=123))
    assert r.status_code == 202 and r.headers["location"] == f"/jobs/{r.json()['id']}"


def test_openapi_docs_and_lab_page(bare):
    spec = bare.get("/openapi.json").json()
    for route in ("/jobs", "/jobs/{job_id}", "/jobs/{job_id}/residual-velocity", "/jobs/{job_id}/snapshots/{k}.png",
                  "/jobs/{job_id}/events", "/jobs/{job_id}/cancel", "/health"):
        assert route in spec["paths"], route
    body = spec["paths"]["/jobs"]["post"]["requestBody"]["content"]["application/json"]["schema"]
    assert {"nose", "impact_velocity", "preset", "plate", "numerics"} <= set(body["properties"])
    assert bare.get("/docs").status_code == 200
    # the answers every job route can give are in the schema, as problems (service.openapi_doc)
    assert spec["components"]["schemas"]["Problem"]["required"] == ["type", "title", "status"]
    velocity = spec["paths"]["/jobs/{job_id}/velocity"]["get"]["responses"]
    assert {"200", "400", "404", "409", "410", "422", "503"} <= set(velocity)
    assert list(velocity["422"]["content"]) == ["application/problem+json"]
    assert "409" not in spec["paths"]["/jobs/{job_id}"]["get"]["responses"]  # any status has a record
    page = bare.get("/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert "/static/lab.js" in page.text
    assert "EventSource" in bare.get("/static/lab.js").text
