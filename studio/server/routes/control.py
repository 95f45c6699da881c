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

    @router.post("/api/autonomy/run", responses={**REFUSED, 422: {"model": m.ErrorResponse}})
    def run_policy(body: m.AutonomyRunRequest | None = None, x_studio_client: str | None = Header(default=None)) -> dict:
        """The policy drives from a reset scene (recorded as an episode of source `policy` unless asked not to)."""
        body = body or m.AutonomyRunRequest()
        return service.run_policy(body.policy, body.bed_height_cm, body.record, client_id(x_studio_client), body.loop,
                                  body.steps)

    @router.post("/api/autonomy/takeover", responses=REFUSED)
    def take_over(body: m.TakeoverRequest | None = None, x_studio_client: str | None = Header(default=None)) -> dict:
        """The operator drives (gizmo or pose stream) from the targets in force; the policy keeps stepping."""
        run = service.autonomy.take_over(client_id(x_studio_client), (body or m.TakeoverRequest()).via)
        return run.telemetry()

    @router.post("/api/autonomy/handback", responses=REFUSED)
    def hand_back(x_studio_client: str | None = Header(default=None)) -> dict:
        """The policy drives again, from the current state."""
        return service.autonomy.hand_back(client_id(x_studio_client)).telemetry()

    @router.post("/api/autonomy/stop", responses=REFUSED)
    def stop_policy(x_studio_client: str | None = Header(default=None)) -> dict:
        """The policy stops; the robot holds where it is."""
        service.autonomy.stop(client_id(x_studio_client))
        return {"stopped": True}

    @router.post("/api/autonomy/predicted_image")
    def predicted_image(body: m.PredictedImageRequest) -> dict:
        """Show (decode) the predicted next left image in the telemetry, or stop."""
        service.autonomy.set_predicted_image(body.show)
        return {"show": body.show}

    @router.get("/api/autonomy")
    def autonomy() -> dict:
        """The policy's run now (None when no policy drives)."""
        return {"run": service.control.snapshot.autonomy}

    return router
