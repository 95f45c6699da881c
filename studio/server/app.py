"""The FastAPI app: a factory that puts the routes of :mod:`studio.server.routes` together.

Handlers never touch the simulation: they read the control thread's published snapshot,
or submit an operation to it through :class:`StudioService`. Every request body is a
pydantic model from :mod:`studio.server.messages`; every refusal is a JSON
``{"error": "...", "code": "..."}`` with a one-line message.
"""

from __future__ import annotations

import asyncio

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

import studio
from studio.core.validation import validation_error_line
from studio.server.api_docs import offline_app
from studio.server.auth import GuardMiddleware
from studio.server.exceptions import BodyTooLarge, StudioServerError
from studio.server.messages import http as m
from studio.server.routes.control import control_router
from studio.server.routes.episodes import episodes_router
from studio.server.routes.jobs import jobs_router
from studio.server.routes.page import mount_page
from studio.server.routes.pose_ws import pose_router
from studio.server.routes.record import record_router
from studio.server.routes.state import StateView, state_router
from studio.server.routes.viser_proxy import viser_proxy_router
from studio.server.service import StudioService
from studio.sim.exceptions import WorldError


def create_app(service: StudioService) -> FastAPI:
    """The studio's ASGI app around a started :class:`StudioService`."""
    view = StateView(service)
    service.relay_key = lambda client, action: view.hub.relay(client, m.ServerNotice(type="key", code=action))
    hub_task: list[asyncio.Task] = []

    async def lifespan(app: FastAPI):
        hub_task.append(asyncio.create_task(view.hub.run()))
        service.jobs.hub.loop = asyncio.get_running_loop()
        yield
        for task in hub_task:
            task.cancel()

    # offline_app: the docs page serves Swagger UI from a package, so /api/docs works without internet
    app = offline_app(title="Repositioning Studio", version=studio.__version__, lifespan=lifespan,
                      description="Teleoperation and recording API. The pose-stream protocol of the WebSocket "
                                  "/ws/pose is the JSON Schema at /api/schema/pose.")
    app.state.studio = view
    _add_error_handlers(app)
    mount_page(app)
    app.include_router(state_router(service, view))
    app.include_router(control_router(service, view))
    app.include_router(record_router(service))
    app.include_router(episodes_router(service, view))
    app.include_router(jobs_router(service.jobs))
    app.include_router(pose_router(service))
    if service.viser_via_proxy:
        app.include_router(viser_proxy_router(service))
    app.add_middleware(GuardMiddleware, token=service.token)
    return app


def _error(status: int, error: str, code: str) -> JSONResponse:
    return JSONResponse(status_code=status, content=m.ErrorResponse(error=error, code=code).model_dump())


def _add_error_handlers(app: FastAPI) -> None:
    """Every refusal as ``{"error": one line, "code": ...}`` with the status that fits it."""

    @app.exception_handler(StudioServerError)
    async def _studio_error(_: Request, exc: StudioServerError) -> JSONResponse:
        return _error(exc.status_code, str(exc), type(exc).__name__)

    @app.exception_handler(WorldError)
    async def _world_error(_: Request, exc: WorldError) -> JSONResponse:
        return _error(400, str(exc), type(exc).__name__)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        return _error(422, validation_error_line(exc), "invalid_request")

    @app.exception_handler(BodyTooLarge)
    async def _too_large(_: Request, exc: BodyTooLarge) -> JSONResponse:
        return _error(413, str(exc), "too_large")

    @app.exception_handler(TimeoutError)
    async def _timeout(_: Request, exc: TimeoutError) -> JSONResponse:
        return _error(503, "the control thread did not answer in time", "timeout")
