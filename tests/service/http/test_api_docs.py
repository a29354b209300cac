"""/docs is Swagger UI from the package's own files: no URL outside the service, every asset served."""
from __future__ import annotations

import re

URL = re.compile(r"""(?:https?:)?//[^\s"'<>)]+""")
ASSET = re.compile(r"""(?:src|href)=["']([^"']+)["']""")


def test_docs_reference_no_external_url_and_serve_every_asset(bare):
    r = bare.get("/docs")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert URL.findall(r.text) == [], URL.findall(r.text)
    assets = ASSET.findall(r.text)
    assert {"/static/swagger/swagger-ui-bundle.js", "/static/swagger/swagger-ui.css"} <= set(assets), assets
    for path in assets:
        got = bare.get(path)
        assert got.status_code == 200 and len(got.content) > 100, path
    assert "SwaggerUIBundle" in bare.get("/static/swagger/swagger-ui-bundle.js").text
    assert "'/openapi.json'" in r.text and '"validatorUrl": null' in r.text  # no badge from validator.swagger.io


def test_the_cdn_docs_are_gone_and_the_licence_ships(bare):
    assert bare.get("/redoc").status_code == 404  # FastAPI's ReDoc loads from a CDN: turned off
    licence = bare.get("/static/swagger/LICENSE")
    assert licence.status_code == 200 and "Apache License" in licence.text


def test_the_page_links_to_the_docs(bare):
    assert 'href="/docs"' in bare.get("/").text


def test_openapi_lists_the_lab_routes(bare):
    paths = bare.get("/openapi.json").json()["paths"]
    for route in ("/jobs/{job_id}/history.csv", "/presets", "/scene-fields"):
        assert route in paths, route
    assert "/docs" not in paths
