"""The studio page, the phone page and their static files (``studio_web/``, no build step)."""

from __future__ import annotations

import os
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

import studio


def web_dir() -> Path:
    """``studio_web/`` (plain HTML/JS/CSS, no build step); ``$STUDIO_WEB_DIR`` overrides."""
    env = os.environ.get("STUDIO_WEB_DIR")
    return Path(env) if env else Path(studio.__file__).resolve().parent.parent / "studio_web"


def mount_page(app: FastAPI) -> None:
    """``/``, ``/phone`` and ``/static`` (a mount, so it is added to the app, not a router)."""
    web = web_dir()

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(web / "index.html", headers={"Cache-Control": "no-store"})

    @app.get("/phone", include_in_schema=False)
    def phone() -> FileResponse:
        return FileResponse(web / "phone.html", headers={"Cache-Control": "no-store"})

    app.mount("/static", StaticFiles(directory=web), name="static")
