"""The API reference page, served offline.

FastAPI's default docs page loads Swagger UI from a CDN and shows a blank page without
internet; :func:`offline_app` builds the app with ``fastapi-offline``, which serves Swagger UI
(5.x, for FastAPI's OpenAPI 3.1 spec) from its own package files. The spec lives at
``/api/openapi.json``; ``/openapi.json``, where FastAPI users look first, redirects there.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.responses import RedirectResponse
from fastapi_offline import FastAPIOffline

DOCS_PATH = "/api/docs"
ASSETS_PATH = "/api/docs/assets"
SPEC_PATH = "/api/openapi.json"


def offline_app(**kwargs: Any) -> FastAPI:
    """A FastAPI app whose docs page (:data:`DOCS_PATH`) and spec need no network."""
    app = FastAPIOffline(docs_url=DOCS_PATH, redoc_url=None, static_url=ASSETS_PATH, openapi_url=SPEC_PATH,
                         **kwargs)

    @app.get("/openapi.json", include_in_schema=False)
    def openapi_alias() -> RedirectResponse:
        return RedirectResponse(SPEC_PATH)

    return app
