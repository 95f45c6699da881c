"""The API reference page, served offline: Swagger UI's files come from the installed
``swagger-ui-bundle`` package, not a CDN, so ``/api/docs`` works on a machine without internet.

FastAPI's default docs page loads Swagger UI from a CDN and shows a blank page offline; its
spec lives at ``/api/openapi.json`` here, and ``/openapi.json`` (where FastAPI users look
first) redirects there.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

DOCS_PATH = "/api/docs"
ASSETS_PATH = "/api/docs/assets"


def swagger_ui_dir() -> Path:
    """The folder of Swagger UI's distribution files inside the installed package."""
    import swagger_ui_bundle

    return Path(swagger_ui_bundle.swagger_ui_path)


def mount_api_docs(app: FastAPI) -> None:
    """Add the offline docs page, its assets and the ``/openapi.json`` alias to ``app``
    (created with ``docs_url=None``)."""
    spec_url = app.openapi_url or "/api/openapi.json"
    app.mount(ASSETS_PATH, StaticFiles(directory=swagger_ui_dir()), name="api-docs-assets")

    @app.get(DOCS_PATH, include_in_schema=False)
    def api_docs() -> HTMLResponse:
        return get_swagger_ui_html(openapi_url=spec_url, title=f"{app.title} — API",
                                   swagger_js_url=f"{ASSETS_PATH}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{ASSETS_PATH}/swagger-ui.css",
                                   swagger_favicon_url=f"{ASSETS_PATH}/favicon-32x32.png")

    @app.get("/openapi.json", include_in_schema=False)
    def openapi_alias() -> RedirectResponse:
        return RedirectResponse(spec_url)
