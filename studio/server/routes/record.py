"""Recording an episode from the live studio: start, stop (returns once the file is indexed)."""

from __future__ import annotations

from fastapi import APIRouter, Header

from studio.server.messages import http as m
from studio.server.routes.client_id import client_id
from studio.server.service import StudioService

REFUSED = {409: {"model": m.ErrorResponse}}


def record_router(service: StudioService) -> APIRouter:
    router = APIRouter()

    @router.post("/api/record/start", response_model=m.RecordingState, responses=REFUSED)
    def record_start(body: m.RecordStartRequest | None = None,
                     x_studio_client: str | None = Header(default=None)) -> m.RecordingState:
        body = body or m.RecordStartRequest()
        rec = service.record_start(client_id(x_studio_client), body.max_steps, body.operator, body.notes,
                                   body.reset_scene)
        return m.RecordingState(**rec.__dict__)

    @router.post("/api/record/stop", response_model=m.RecordingState, responses=REFUSED)
    def record_stop(x_studio_client: str | None = Header(default=None)) -> m.RecordingState:
        rec = service.record_stop(client_id(x_studio_client))
        return m.RecordingState(**rec.__dict__)

    return router
