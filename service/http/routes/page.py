"""The lab page at / (its assets are mounted at /static by service.http.app)."""
from __future__ import annotations

import atexit
import contextlib
from importlib.resources import as_file, files
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse

from ...problems import ProblemError

# the checkout's top-level static/ (a source tree on PYTHONPATH, or an editable install)
SOURCE_STATIC = Path(__file__).resolve().parents[3] / "static"


def _static_dir() -> Path:
    """The page's folder: the top-level static/ of the checkout, which a wheel ships as the package
    data of service.static (pyproject's package-dir), installed at service/static. StaticFiles and
    FileResponse need a real folder: installed as files that is the folder itself; from a zip,
    as_file makes a copy that lasts as long as the process."""
    installed = files("service") / "static"
    if installed.is_dir():
        assets = contextlib.ExitStack()
        atexit.register(assets.close)
        return assets.enter_context(as_file(installed))
    return SOURCE_STATIC


STATIC_DIR = _static_dir()

router = APIRouter()


@router.get("/", include_in_schema=False)
def index():
    page = STATIC_DIR / "index.html"
    if not page.exists():
        raise ProblemError(404, None, None, "the lab page (static/index.html) is not installed")
    return FileResponse(page, media_type="text/html")
