"""The FastAPI app: the page, the REST API, and the WebSockets ``/ws/state`` and ``/ws/pose``.

Handlers never touch the simulation: they read the control thread's published snapshot,
or submit an operation to it through :class:`StudioService`. Every request body is a
pydantic model from :mod:`studio.server.messages`; every refusal is a JSON
``{"error": "...", "code": "..."}`` with a one-line message.
"""

from __future__ import annotations

import asyncio
import base64
import io
import logging
import os
import re
import time
from pathlib import Path
from typing import Any

import numpy as np
import viser
from fastapi import FastAPI, Header, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from PIL import Image

import studio
from studio.core.validation import validation_error_line
from studio.server import messages as m
from studio.server.auth import BodyTooLarge, GuardMiddleware, TokenBucket
from studio.server.control_thread import SOURCES, Snapshot
from studio.server.exceptions import Conflict, StudioServerError
from studio.server.scene import viser_client_path
from studio.server.service import StudioService
from studio.sim.exceptions import WorldError
from studio.sim.world import BED_HEIGHT_RANGE_CM
from studio.teleop.pose_stream import (MAX_MESSAGE_BYTES, CalibrateMessage, PoseMessageError, parse_client_message,
                                       pose_protocol_json_schema)

log = logging.getLogger(__name__)

STATE_PERIOD_S = 0.05
POSE_RATE_PER_S = 240.0  # a 120 Hz mocap suit fits twice over; 1 kHz floods do not
POSE_BURST = 60.0
NOTICE_PERIOD_S = 1.0
STATS_CACHE_S = 0.5
_CLIENT_RE = re.compile(r"^[A-Za-z0-9_-]{4,64}$")


def web_dir() -> Path:
    """``studio_web/`` (plain HTML/JS/CSS, no build step); ``$STUDIO_WEB_DIR`` overrides."""
    env = os.environ.get("STUDIO_WEB_DIR")
    return Path(env) if env else Path(studio.__file__).resolve().parent.parent / "studio_web"


def _client_id(value: str | None) -> str | None:
    if value is None or value == "":
        return None
    if not _CLIENT_RE.match(value):
        raise StudioServerError(f"client id must be 4-64 letters, digits, '-' or '_', got {value[:80]!r}")
    return value


def _png_data_url(image: np.ndarray | None) -> str | None:
    if image is None:
        return None
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG", compress_level=1)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


class _StateHub:
    """Fans the 20 Hz state out to every ``/ws/state`` client; a slow client only drops frames."""

    def __init__(self, app_state: "_AppState") -> None:
        self._app = app_state
        self.queues: set[asyncio.Queue[str]] = set()
        self._images_step: int | None = None
        self._images: dict[str, str] | None = None
        self._serial = -1

    async def run(self) -> None:
        while True:
            await asyncio.sleep(STATE_PERIOD_S)
            if not self.queues:
                continue
            try:
                snap = self._app.service.control.snapshot
            except StudioServerError:
                continue
            if snap.serial == self._serial:
                continue
            self._serial = snap.serial
            try:
                text = self.frame(snap)
            except Exception:  # noqa: BLE001 - keep broadcasting
                log.exception("building the state frame failed")
                continue
            for queue in list(self.queues):
                if queue.full():
                    queue.get_nowait()
                queue.put_nowait(text)

    def frame(self, snap: Snapshot) -> str:
        state = self._app.state_response(snap)
        obs = snap.observation
        if obs.step != self._images_step or self._images is None:  # encoded once per step for everyone
            self._images = {"left": _png_data_url(obs.left_image), "right": _png_data_url(obs.right_image)}
            self._images_step = obs.step
        return m.StateMessage(**state.model_dump(), images=self._images).model_dump_json()


class _AppState:
    def __init__(self, service: StudioService) -> None:
        self.service = service
        self.hub = _StateHub(self)
        self._stats: tuple[float, dict[str, Any]] = (0.0, {})

    def loop_stats(self) -> m.LoopStats:
        now = time.monotonic()
        cached_at, stats = self._stats
        if now - cached_at > STATS_CACHE_S or not stats:
            stats = self.service.control.stats()
            self._stats = (now, stats)
        scene = self.service.scene
        return m.LoopStats(**stats, scene_updates_per_s=scene.updates_per_s if scene else 0.0)

    def state_response(self, snap: Snapshot | None = None) -> m.StateResponse:
        service = self.service
        snap = snap or service.control.snapshot
        obs = snap.observation
        holder = service.lock.holder
        control = m.ControlLockState(holder=holder.client_id if holder else None,
                                     holder_label=holder.label if holder else "",
                                     held_for_s=time.monotonic() - holder.since_s if holder else 0.0)
        rec = snap.recording
        return m.StateResponse(
            step=obs.step, time_s=obs.time_s,
            joint_angles_rad=obs.joint_angles_rad.tolist(),
            joint_targets_rad=obs.commanded_angles_rad.tolist(),
            joint_torques_nm=obs.joint_torques_nm.tolist(),
            impedance_mode=obs.impedance_mode.value,
            operator_mode=snap.operator_mode.value,
            recording=rec.recording,
            recording_state=m.RecordingState(recording=rec.recording, episode_id=rec.episode_id, steps=rec.steps,
                                             max_steps=rec.max_steps, last_episode_id=rec.last_episode_id,
                                             last_error=rec.last_error),
            source=snap.source, source_done=snap.source_done, bed_height_cm=snap.bed_height_cm,
            control=control,
            pose_stream=m.PoseStreamState(connections=service.pose_connections, status=snap.pose_status),
            viewers=m.ViewerCounts(pages=len(self.hub.queues),
                                   views_3d=len(service.viser.get_clients()) if service.viser else 0),
            loop=self.loop_stats(),
            last_error=service.control.fatal_error or snap.last_error,
        )


def _error(status: int, error: str, code: str) -> JSONResponse:
    return JSONResponse(status_code=status, content=m.ErrorResponse(error=error, code=code).model_dump())


def create_app(service: StudioService) -> FastAPI:
    """The studio's ASGI app around a started :class:`StudioService`."""
    state = _AppState(service)
    hub_task: list[asyncio.Task] = []

    async def lifespan(app: FastAPI):
        hub_task.append(asyncio.create_task(state.hub.run()))
        yield
        for task in hub_task:
            task.cancel()

    app = FastAPI(title="Repositioning Studio", version=studio.__version__, lifespan=lifespan,
                  docs_url="/api/docs", openapi_url="/api/openapi.json", redoc_url=None,
                  description="Teleoperation and recording API. The pose-stream protocol of the WebSocket "
                              "/ws/pose is the JSON Schema at /api/schema/pose.")
    app.state.studio = state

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

    # ------------------------------------------------------------- page
    web = web_dir()

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(web / "index.html", headers={"Cache-Control": "no-store"})

    @app.get("/phone", include_in_schema=False)
    def phone() -> FileResponse:
        return FileResponse(web / "phone.html", headers={"Cache-Control": "no-store"})

    app.mount("/static", StaticFiles(directory=web), name="static")

    # ------------------------------------------------------------ reads
    @app.get("/api/health", response_model=m.HealthResponse)
    def health() -> m.HealthResponse:
        control = service.control
        return m.HealthResponse(ok=control.running, version=studio.__version__,
                                uptime_s=time.monotonic() - service.started_at,
                                control_running=control.running, viser_port=service.viser_port)

    @app.get("/api/config", response_model=m.ServerConfigResponse)
    def config() -> m.ServerConfigResponse:
        return m.ServerConfigResponse(
            viser_port=service.viser_port, viser_via_proxy=service.viser_via_proxy,
            token_required=service.token is not None, bed_height_range_cm=BED_HEIGHT_RANGE_CM,
            sources=list(SOURCES), keys=m.server_config_keys(), default_episode_steps=m.DEFAULT_EPISODE_STEPS)

    @app.get("/api/state", response_model=m.StateResponse)
    def get_state() -> m.StateResponse:
        return state.state_response()

    @app.get("/api/stats", response_model=m.LoopStats)
    def get_stats() -> m.LoopStats:
        stats = service.control.stats()
        return m.LoopStats(**stats, scene_updates_per_s=service.scene.updates_per_s)

    @app.post("/api/stats/reset", response_model=m.LoopStats)
    def reset_stats() -> m.LoopStats:
        """Start a new measurement window (returns the figures of the one that ended)."""
        stats = service.control.stats(reset=True)
        return m.LoopStats(**stats, scene_updates_per_s=service.scene.updates_per_s)

    @app.get("/api/schema/pose")
    def pose_schema() -> JSONResponse:
        return JSONResponse(pose_protocol_json_schema(), media_type="application/schema+json")

    @app.get("/api/control", response_model=m.ControlLockState)
    def get_control() -> m.ControlLockState:
        return state.state_response().control

    # ----------------------------------------------------------- writes
    @app.post("/api/control/take", response_model=m.ControlLockState,
              responses={409: {"model": m.ErrorResponse}})
    def take_control(body: m.ControlRequest) -> m.ControlLockState:
        service.lock.take(body.client_id, body.label, body.force)
        return state.state_response().control

    @app.post("/api/control/release", response_model=m.ControlLockState,
              responses={409: {"model": m.ErrorResponse}})
    def release_control(body: m.ControlRequest) -> m.ControlLockState:
        service.lock.release(body.client_id)
        return state.state_response().control

    @app.post("/api/mode", response_model=m.ModeResponse, responses={409: {"model": m.ErrorResponse}})
    def set_mode(body: m.ModeRequest, x_studio_client: str | None = Header(default=None)) -> m.ModeResponse:
        mode = service.set_mode(body.mode, _client_id(x_studio_client))
        return m.ModeResponse(operator_mode=mode.value)

    @app.post("/api/bed_height", response_model=m.BedHeightResponse, responses={409: {"model": m.ErrorResponse}})
    def set_bed_height(body: m.BedHeightRequest,
                       x_studio_client: str | None = Header(default=None)) -> m.BedHeightResponse:
        return m.BedHeightResponse(bed_height_cm=service.set_bed_height(body.bed_height_cm,
                                                                        _client_id(x_studio_client)))

    @app.post("/api/reset", response_model=m.StateResponse, responses={409: {"model": m.ErrorResponse}})
    def reset(body: m.ResetRequest | None = None, x_studio_client: str | None = Header(default=None)) -> m.StateResponse:
        service.reset(body.bed_height_cm if body else None, _client_id(x_studio_client))
        return state.state_response()

    @app.post("/api/source", response_model=m.SourceResponse, responses={409: {"model": m.ErrorResponse}})
    def set_source(body: m.SourceRequest, x_studio_client: str | None = Header(default=None)) -> m.SourceResponse:
        return m.SourceResponse(source=service.select_source(body.source, body.seed, _client_id(x_studio_client)))

    @app.post("/api/record/start", response_model=m.RecordingState, responses={409: {"model": m.ErrorResponse}})
    def record_start(body: m.RecordStartRequest | None = None,
                     x_studio_client: str | None = Header(default=None)) -> m.RecordingState:
        body = body or m.RecordStartRequest()
        rec = service.record_start(_client_id(x_studio_client), body.max_steps, body.operator, body.notes,
                                   body.reset_scene)
        return m.RecordingState(**rec.__dict__)

    @app.post("/api/record/stop", response_model=m.RecordingState, responses={409: {"model": m.ErrorResponse}})
    def record_stop(x_studio_client: str | None = Header(default=None)) -> m.RecordingState:
        rec = service.record_stop(_client_id(x_studio_client))
        return m.RecordingState(**rec.__dict__)

    @app.post("/api/pose/calibrate", response_model=m.PoseStreamState, responses={409: {"model": m.ErrorResponse}})
    def calibrate_pose(x_studio_client: str | None = Header(default=None)) -> m.PoseStreamState:
        status = service.calibrate_pose(_client_id(x_studio_client))
        return m.PoseStreamState(connections=service.pose_connections, status=status)

    # ------------------------------------------------------- websockets
    @app.websocket("/ws/state")
    async def ws_state(ws: WebSocket) -> None:
        await ws.accept()
        queue: asyncio.Queue[str] = asyncio.Queue(maxsize=1)
        try:
            queue.put_nowait(state.hub.frame(service.control.snapshot))
        except Exception:  # noqa: BLE001 - the hub's next frame will do
            pass
        state.hub.queues.add(queue)

        async def pump() -> None:
            while True:
                await ws.send_text(await queue.get())

        sender = asyncio.create_task(pump())
        limiter = TokenBucket(20.0, 40.0)
        try:
            while True:
                message = await ws.receive()
                if message["type"] == "websocket.disconnect":
                    break
                if not limiter.allow():
                    continue
                raw = message.get("text") if message.get("text") is not None else message.get("bytes") or b""
                try:
                    if len(raw) > 4096:
                        raise ValueError(f"message of {len(raw)} bytes; this socket takes only small "
                                         '{"type": "ping"} messages')
                    m.StateClientMessage.model_validate_json(raw)
                except ValueError as exc:
                    await ws.send_text(m.ServerNotice(type="error", code="invalid_message",
                                                      error=_first_line(exc)).model_dump_json())
                    continue
                await ws.send_text(m.ServerNotice(type="pong").model_dump_json())
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass  # the client went away
        finally:
            state.hub.queues.discard(queue)
            sender.cancel()

    @app.websocket("/ws/pose")
    async def ws_pose(ws: WebSocket) -> None:
        await _pose_session(ws, service)

    if service.viser_via_proxy:
        _mount_viser_proxy(app, service)

    app.add_middleware(GuardMiddleware, token=service.token)
    return app


def _first_line(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return " ".join(t.strip() for t in text[:3])[:300] if text else type(exc).__name__


class _Notices:
    """At most one notice per kind per second to one client (a flood gets one clear answer per second)."""

    def __init__(self, ws: WebSocket) -> None:
        self._ws = ws
        self._last: dict[str, float] = {}
        self.suppressed: dict[str, int] = {}

    async def send(self, code: str, error: str, kind: str = "error", detail: dict | None = None,
                   always: bool = False) -> None:
        now = time.monotonic()
        if not always and now - self._last.get(code, -1e9) < NOTICE_PERIOD_S:
            self.suppressed[code] = self.suppressed.get(code, 0) + 1
            return
        self._last[code] = now
        skipped = self.suppressed.pop(code, 0)
        if skipped:
            detail = {**(detail or {}), "suppressed_since_last": skipped}
        await self._ws.send_text(m.ServerNotice(type=kind, code=code, error=error, detail=detail).model_dump_json())


async def _pose_session(ws: WebSocket, service: StudioService) -> None:
    """One pose-stream sender: validate, rate-limit, check the control lock, hand to the source."""
    try:
        client_id = _client_id(ws.query_params.get("client_id"))
    except StudioServerError as exc:
        await ws.close(code=1008, reason=str(exc)[:120])
        return
    await ws.accept()
    service.pose_connected(ws)
    notices = _Notices(ws)
    limiter = TokenBucket(POSE_RATE_PER_S, POSE_BURST)
    counts = {"accepted": 0, "rejected": 0, "rate_limited": 0}
    last_status = time.monotonic()
    try:
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                break
            arrived_s = time.monotonic()
            raw = message.get("text")
            if raw is None:
                raw = message.get("bytes") or b""
            size = len(raw) if isinstance(raw, bytes) else len(raw.encode("utf-8", "surrogatepass"))
            if size > MAX_MESSAGE_BYTES:
                await ws.close(code=1009, reason=f"message of {size} bytes exceeds the {MAX_MESSAGE_BYTES}-byte limit")
                return
            if not limiter.allow(arrived_s):
                counts["rate_limited"] += 1
                await notices.send("rate_limited", f"too many messages: at most {POSE_RATE_PER_S:g} per second; "
                                   "extra frames are dropped and the robot keeps the last accepted pose")
                continue
            try:
                msg = parse_client_message(raw)
                pose = service.pose_input(ws, client_id)
                if isinstance(msg, CalibrateMessage):
                    pose.calibrate()
                    await notices.send("calibrated", "", kind="status", detail=pose.status, always=True)
                else:
                    pose.submit(msg, arrived_s)
                counts["accepted"] += 1
            except PoseMessageError as exc:
                counts["rejected"] += 1
                await notices.send(f"invalid:{exc}", str(exc))
            except (StudioServerError, Conflict) as exc:
                counts["rejected"] += 1
                await notices.send(type(exc).__name__, str(exc))
            now = time.monotonic()
            if now - last_status >= NOTICE_PERIOD_S:
                last_status = now
                pose = service.control.pose
                detail = {**counts, "active": service.control.source_name == "pose_stream",
                          **(pose.status if pose is not None else {})}
                await notices.send("status", "", kind="status", detail=detail, always=True)
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass  # the client went away
    finally:
        service.pose_disconnected(ws)


def _mount_viser_proxy(app: FastAPI, service: StudioService) -> None:
    """Token mode: the viser client and its websocket through this (authenticated) port."""
    import websockets

    client_html = Path(viser.__file__).parent / "client" / "build" / "index.html"

    @app.get("/viser/", include_in_schema=False)
    def viser_client() -> HTMLResponse:
        return HTMLResponse(client_html.read_bytes())

    @app.websocket("/viser/ws/{client_id}")
    async def viser_ws(ws: WebSocket, client_id: str) -> None:
        if not _CLIENT_RE.match(client_id):
            await ws.close(code=1008, reason="bad client id")
            return
        upstream_url = f"ws://127.0.0.1:{service.viser_port}{viser_client_path(client_id)}"
        protocols = ws.scope.get("subprotocols") or []
        async with websockets.connect(upstream_url, subprotocols=protocols, max_size=None,
                                      compression=None) as upstream:
            await ws.accept(subprotocol=upstream.subprotocol)

            async def down() -> None:
                async for data in upstream:
                    if isinstance(data, bytes):
                        await ws.send_bytes(data)
                    else:
                        await ws.send_text(data)

            async def up() -> None:
                while True:
                    message = await ws.receive()
                    if message["type"] == "websocket.disconnect":
                        return
                    data = message.get("bytes")
                    await upstream.send(data if data is not None else message.get("text", ""))

            tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
            try:
                await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            finally:
                for task in tasks:
                    task.cancel()
