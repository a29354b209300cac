"""Every file of the lab page (the top-level static/ and its subfolders) is package data of
service.static, so an installed wheel serves it: setuptools globs do not cross folders, a new
subfolder needs a package of its own (and its pattern)."""
from __future__ import annotations

from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python 3.11+

ROOT = Path(__file__).resolve().parents[3]
STATIC = ROOT / "static"


def test_package_data_covers_every_static_file():
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert tool["package-dir"]["service.static"] == "static"
    data = tool["package-data"]
    folders = {p.parent.relative_to(STATIC).as_posix() for p in STATIC.rglob("*") if p.is_file()}
    assert "swagger" in folders
    for folder in folders:
        package = "service.static" + ("" if folder == "." else "." + folder.replace("/", "."))
        assert package in tool["packages"], f"{folder}: not a package of the wheel (pyproject packages)"
        assert data.get(package) == ["*"], f"{folder}: its files are not package data of {package}"


def test_the_page_is_served_from_the_top_level_static_folder(bare):
    from service.http.routes import page

    assert page.STATIC_DIR.resolve() == STATIC.resolve()  # a checkout: no copy under service/
    assert not (ROOT / "service" / "static").exists()


def test_page_modules_are_served(bare):
    page = bare.get("/").text
    assert '<script type="module" src="/static/lab.js">' in page
    for name in ("lab.js", "api.js", "fmt.js", "form.js", "jobs.js", "job.js", "compare.js", "plot.js", "lab.css"):
        r = bare.get(f"/static/{name}")
        assert r.status_code == 200 and len(r.text) > 200, name
