"""/docs: Swagger UI from the package's own files (static/swagger, Apache-2.0, see its
LICENSE), so the API docs work with no network. FastAPI's own /docs and /redoc load from a CDN:
service.http.app turns them off."""
from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_swagger_ui_html

router = APIRouter()

ASSETS = "/static/swagger"


@router.get("/docs", include_in_schema=False)
def swagger_ui(request: Request):
    return get_swagger_ui_html(
        openapi_url=request.app.openapi_url, title=f"{request.app.title}: API docs",
        swagger_js_url=f"{ASSETS}/swagger-ui-bundle.js", swagger_css_url=f"{ASSETS}/swagger-ui.css",
        swagger_favicon_url="/static/favicon.svg",
        # no online validator badge: it would fetch from validator.swagger.io
        swagger_ui_parameters={"validatorUrl": None})
