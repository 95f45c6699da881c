"""The pose stream on the server: ``/ws/pose`` (senders), ``/api/pose/calibrate``, ``/api/schema/pose``.

Each message is validated (:mod:`studio.server.messages.pose`), rate-limited, checked against
the control lock and the stream's owner, then handed to the pose-stream source
(:func:`apply_pose_message`); a bad message gets one notice a second and the connection stays
open. A frame that drives nothing because of who sends it or when (another connection owns the
stream, the stream is not the active source, it is not calibrated) is answered on every such
frame, with the fixed code that says which.
"""

from __future__ import annotations

import time

from fastapi import APIRouter, Header, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse

from studio.server.auth import TokenBucket
from studio.server.exceptions import (
    Conflict,
    ControlHeld,
    NotControlHolder,
    NotPoseOwner,
    PoseStreamUnavailable,
    StudioServerError,
)
from studio.server.messages import http as m
from studio.server.messages.pose import (
    MAX_MESSAGE_BYTES,
    CalibrateMessage,
    PoseErrorCode,
    PoseMessage,
    parse_client_message,
    pose_protocol_json_schema,
)
from studio.server.routes.client_id import client_id
from studio.server.service import StudioService
from studio.teleop.exceptions import PoseMessageError
from studio.teleop.pose_stream import PoseStreamSource

POSE_RATE_PER_S = 240.0  # a 120 Hz mocap suit fits twice over; 1 kHz floods do not
POSE_BURST = 60.0
NOTICE_PERIOD_S = 1.0

REFUSED = {409: {"model": m.ErrorResponse}}
#: refusals a sender hears on every frame they apply to (short notices: at most one per frame it sends)
EVERY_FRAME = frozenset({"not_owner", "not_active", "not_calibrated"})
NOT_CALIBRATED = ('frame held: this stream is not calibrated (a new stream, or the stream passed back to you after '
                  'another sender left): hold the calibration posture and send {"type": "calibrate"}')
NOT_ACTIVE = ('frame ignored: the pose stream is not driving (source: {source}); select it with POST /api/source '
              '{{"source": "pose_stream"}} or the page\'s source menu')


def apply_pose_message(source: PoseStreamSource, msg: PoseMessage | CalibrateMessage,
                       received_at_s: float | None = None) -> list[str]:
    """What a validated message means to the source: a frame is submitted, a calibrate calibrates.

    Returns:
        The frame's names that map to no segment (they drive nothing).

    Raises:
        PoseMessageError: A calibrate before any frame (``not_calibrated``), a frame none of
            whose names is a segment (``unknown_segment``).
    """
    if isinstance(msg, CalibrateMessage):
        source.calibrate(msg.pose, msg.bones, msg.segment_map)
        return []
    return source.submit(msg.to_frame(), received_at_s)


def error_code(exc: Exception) -> PoseErrorCode:
    """The protocol's fixed code for an error met while handling a pose message."""
    if isinstance(exc, PoseMessageError):
        return exc.code  # type: ignore[return-value]
    if isinstance(exc, (NotPoseOwner, ControlHeld, NotControlHolder)):
        return "not_owner"
    if isinstance(exc, PoseStreamUnavailable):
        return "not_active"
    return "invalid"


def receive_pose_message(source: PoseStreamSource, raw: str | bytes,
                         received_at_s: float | None = None) -> PoseMessage | CalibrateMessage:
    """Parse one raw client message and apply it, as ``/ws/pose`` does (without its lock and rate checks).

    Raises:
        PoseMessageError: The message is invalid, or a calibrate comes before any frame.
    """
    msg = parse_client_message(raw)
    apply_pose_message(source, msg, received_at_s)
    return msg


class _Notices:
    """At most one notice per kind per second to one client (a flood gets one clear answer per second)."""

    def __init__(self, ws: WebSocket) -> None:
        self._ws = ws
        self._last: dict[str, float] = {}
        self.suppressed: dict[str, int] = {}

    async def send(self, code: str, error: str, kind: str = "error", detail: dict | None = None,
                   always: bool = False, key: str | None = None) -> None:
        """One notice; ``key`` (default: the code) is what at most one per second is counted by."""
        key = code if key is None else key
        now = time.monotonic()
        if not always and now - self._last.get(key, -1e9) < NOTICE_PERIOD_S:
            self.suppressed[key] = self.suppressed.get(key, 0) + 1
            return
        self._last[key] = now
        skipped = self.suppressed.pop(key, 0)
        if skipped:
            detail = {**(detail or {}), "suppressed_since_last": skipped}
        await self._ws.send_text(m.ServerNotice(type=kind, code=code, error=error, detail=detail).model_dump_json())


async def _pose_session(ws: WebSocket, service: StudioService) -> None:
    """One pose-stream sender: validate, rate-limit, check the control lock, hand to the source."""
    try:
        sender_id = client_id(ws.query_params.get("client_id"))
    except StudioServerError as exc:
        await ws.close(code=1008, reason=str(exc)[:120])
        return
    await ws.accept()
    service.pose_connected(ws)
    notices = _Notices(ws)
    limiter = TokenBucket(POSE_RATE_PER_S, POSE_BURST)
    counts = {"accepted": 0, "rejected": 0, "rate_limited": 0, "ignored": 0}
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
                reason = f"message of {size} bytes exceeds the {MAX_MESSAGE_BYTES}-byte limit"
                await notices.send("too_large", reason, always=True)
                await ws.close(code=1009, reason=reason)
                return
            if not limiter.allow(arrived_s):
                counts["rate_limited"] += 1
                await notices.send("rate_limited", f"too many messages: at most {POSE_RATE_PER_S:g} per second; "
                                   "extra frames are dropped and the robot keeps the last accepted pose")
                continue
            try:
                msg = parse_client_message(raw)
                pose = service.pose_input(ws, sender_id, label=sender_id or f"pose connection {id(ws) % 10000}")
                unmapped = apply_pose_message(pose, msg, arrived_s)
                if isinstance(msg, CalibrateMessage):
                    await notices.send("calibrated", "", kind="status", detail=pose.status, always=True)
                counts["accepted"] += 1
                if not isinstance(msg, CalibrateMessage):  # never silent: a frame that drives nothing says why
                    if not pose.calibrated:
                        counts["ignored"] += 1
                        await notices.send("not_calibrated", NOT_CALIBRATED, always=True)
                    elif not service.pose_driving():
                        counts["ignored"] += 1
                        await notices.send("not_active", NOT_ACTIVE.format(source=service.control.source_name),
                                           always=True)
                if unmapped:
                    await notices.send("unknown_segment", f"{', '.join(unmapped)} map to no segment and drive "
                                       "nothing; map them with a calibrate message's segment_map",
                                       detail={"names": unmapped}, key=f"unknown_segment:{','.join(unmapped)}")
            except (PoseMessageError, StudioServerError, Conflict) as exc:
                counts["rejected"] += 1
                code = error_code(exc)
                # a frame refused for who sends it is answered every time; malformed floods once a second
                await notices.send(code, str(exc), key=f"{code}:{exc}", always=code in EVERY_FRAME)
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


def pose_router(service: StudioService) -> APIRouter:
    router = APIRouter()

    @router.get("/api/schema/pose")
    def pose_schema() -> JSONResponse:
        return JSONResponse(pose_protocol_json_schema(), media_type="application/schema+json")

    @router.post("/api/pose/calibrate", response_model=m.PoseStreamState, responses=REFUSED)
    def calibrate_pose(body: m.PoseCalibrateRequest | None = None,
                       x_studio_client: str | None = Header(default=None)) -> m.PoseStreamState:
        status = service.calibrate_pose(client_id(x_studio_client), (body or m.PoseCalibrateRequest()).pose)
        return m.PoseStreamState(connections=service.pose_connections, status=status)

    @router.websocket("/ws/pose")
    async def ws_pose(ws: WebSocket) -> None:
        await _pose_session(ws, service)

    return router
