"""Who drives and how: the control lock, the impedance mode, the bed, a reset, the command source."""

from __future__ import annotations

from fastapi import APIRouter, Header

from studio.server.messages import http as m
from studio.server.routes.client_id import client_id
from studio.server.routes.state import StateView
from studio.server.service import StudioService

REFUSED = {409: {"model": m.ErrorResponse}}


def control_router(service: StudioService, view: StateView) -> APIRouter:
    router = APIRouter()

    @router.get("/api/control", response_model=m.ControlLockState)
    def get_control() -> m.ControlLockState:
        return view.control_lock()

    @router.post("/api/control/take", response_model=m.ControlLockState, responses=REFUSED)
    def take_control(body: m.ControlRequest) -> m.ControlLockState:
        service.lock.take(body.client_id, body.label, body.force)
        return view.control_lock()

    @router.post("/api/control/release", response_model=m.ControlLockState, responses=REFUSED)
    def release_control(body: m.ControlRequest) -> m.ControlLockState:
        service.lock.release(body.client_id)
        return view.control_lock()

    @router.post("/api/mode", response_model=m.ModeResponse, responses=REFUSED)
    def set_mode(body: m.ModeRequest, x_studio_client: str | None = Header(default=None)) -> m.ModeResponse:
        mode = service.set_mode(body.mode, client_id(x_studio_client))
        return m.ModeResponse(operator_mode=mode.value)

    @router.post("/api/bed_height", response_model=m.BedHeightResponse, responses=REFUSED)
    def set_bed_height(body: m.BedHeightRequest,
                       x_studio_client: str | None = Header(default=None)) -> m.BedHeightResponse:
        return m.BedHeightResponse(bed_height_cm=service.set_bed_height(body.bed_height_cm,
                                                                        client_id(x_studio_client)))

    @router.post("/api/reset", response_model=m.StateResponse, responses=REFUSED)
    def reset(body: m.ResetRequest | None = None, x_studio_client: str | None = Header(default=None)) -> m.StateResponse:
        service.reset(body.bed_height_cm if body else None, client_id(x_studio_client))
        return view.state_response()

    @router.post("/api/source", response_model=m.SourceResponse, responses=REFUSED)
    def set_source(body: m.SourceRequest, x_studio_client: str | None = Header(default=None)) -> m.SourceResponse:
        return m.SourceResponse(source=service.select_source(body.source, body.seed, client_id(x_studio_client)))

    return router
