"""What the studio is doing now: ``/api/health``, ``/api/config``, ``/api/state``, ``/api/stats`` and ``/ws/state``.

:class:`StateView` turns the control thread's snapshot into the wire's
:class:`~studio.server.messages.http.StateResponse`; :class:`StateHub` fans it out at 20 Hz to
every ``/ws/state`` client, a slow client only dropping frames.
"""

from __future__ import annotations

import asyncio
import base64
import collections
import io
import logging
import time
from typing import Any

import numpy as np
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from PIL import Image
from pydantic import ValidationError

import studio
from studio.core.validation import validation_error_line
from studio.server.auth import TokenBucket
from studio.server.control_thread import SOURCES, Snapshot
from studio.server.exceptions import StudioServerError
from studio.server.messages import http as m
from studio.server.routes.client_id import client_id
from studio.server.service import StudioService
from studio.sim.world import BED_HEIGHT_RANGE_CM

log = logging.getLogger(__name__)

STATE_PERIOD_S = 0.05
STATS_CACHE_S = 0.5
# /ws/state takes only keep-alives: a few per second, a few bytes each
STATE_CLIENT_RATE_PER_S = 20.0
STATE_CLIENT_BURST = 40.0
STATE_CLIENT_MAX_BYTES = 4096


def png_data_url(image: np.ndarray | None) -> str | None:
    if image is None:
        return None
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG", compress_level=1)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


class StateView:
    """The studio's state as the wire shows it; the loop figures are cached for half a second."""

    def __init__(self, service: StudioService) -> None:
        self.service = service
        self.hub = StateHub(self)
        self._stats: tuple[float, dict[str, Any]] = (0.0, {})

    def loop_stats(self) -> m.LoopStats:
        now = time.monotonic()
        cached_at, stats = self._stats
        if now - cached_at > STATS_CACHE_S or not stats:
            stats = self.service.control.stats()
            self._stats = (now, stats)
        scene = self.service.scene
        return m.LoopStats(**stats, scene_updates_per_s=scene.updates_per_s if scene else 0.0)

    def control_lock(self) -> m.ControlLockState:
        holder = self.service.lock.holder
        return m.ControlLockState(holder=holder.client_id if holder else None,
                                  holder_label=holder.label if holder else "",
                                  held_for_s=time.monotonic() - holder.since_s if holder else 0.0,
                                  refused_actions=self.service.lock.refused_actions,
                                  last_refusal=self.service.lock.last_refusal)

    def replay_status(self) -> m.ReplayStatus:
        current = self.service.review.replay
        if current is None:
            return m.ReplayStatus(active=False)
        return m.ReplayStatus(active=True, episode_id=current.episode_id, step=current.step, steps=current.steps,
                              client_id=current.client_id)

    def state_response(self, snap: Snapshot | None = None) -> m.StateResponse:
        service = self.service
        snap = snap or service.control.snapshot
        obs = snap.observation
        rec = snap.recording
        return m.StateResponse(
            step=obs.step, time_s=obs.time_s,
            joint_angles_rad=obs.joint_angles_rad.tolist(),
            joint_targets_rad=obs.commanded_angles_rad.tolist(),
            joint_torques_nm=obs.joint_torques_nm.tolist(),
            impedance_mode=obs.impedance_mode.value,
            operator_mode=snap.operator_mode.value,
            recording=rec.recording,
            recording_state=m.RecordingState(**rec.__dict__),  # as the record routes answer it
            source=snap.source, source_done=snap.source_done, bed_height_cm=snap.bed_height_cm,
            control=self.control_lock(),
            pose_stream=m.PoseStreamState(connections=service.pose_connections, status=snap.pose_status),
            viewers=m.ViewerCounts(pages=len(self.hub.channels),
                                   views_3d=len(service.viser.get_clients()) if service.viser else 0),
            loop=self.loop_stats(),
            review=self.replay_status(),
            held_for=snap.held_for,
            autonomy=snap.autonomy,
            last_error=service.control.fatal_error or snap.last_error,
        )


class _Channel:
    """What one ``/ws/state`` client is sent: the latest state frame (older ones are dropped) and
    notices (relayed keys, errors), which are never dropped for a frame."""

    def __init__(self, client_id: str | None) -> None:
        self.client_id = client_id
        self.frame: str | None = None
        self.notices: collections.deque[str] = collections.deque(maxlen=64)
        self.ready = asyncio.Event()

    def put_frame(self, text: str) -> None:
        self.frame = text
        self.ready.set()

    def put_notice(self, text: str) -> None:
        self.notices.append(text)
        self.ready.set()

    async def next_messages(self) -> list[str]:
        await self.ready.wait()
        self.ready.clear()
        out = list(self.notices)
        self.notices.clear()
        if self.frame is not None:
            out.append(self.frame)
            self.frame = None
        return out


class StateHub:
    """Fans the 20 Hz state out to every ``/ws/state`` client; a slow client only drops frames.

    A frame goes out when the control thread published a new step or the 3D replay moved (the
    robot holds still during a replay, so the step alone would not tell)."""

    def __init__(self, view: StateView) -> None:
        self._view = view
        self.channels: set[_Channel] = set()
        self._images_step: int | None = None
        self._images: dict[str, str] | None = None
        self._seen: tuple[int, int] = (-1, -1)
        self._loop: asyncio.AbstractEventLoop | None = None

    async def run(self) -> None:
        self._loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(STATE_PERIOD_S)
            if not self.channels:
                continue
            try:
                snap = self._view.service.control.snapshot
            except StudioServerError:
                continue
            seen = (snap.serial, self._view.service.review.revision)
            if seen == self._seen:
                continue
            self._seen = seen
            try:
                text = self.frame(snap)
            except Exception:  # noqa: BLE001 - keep broadcasting
                log.exception("building the state frame failed")
                continue
            for channel in list(self.channels):
                channel.put_frame(text)

    def relay(self, client_id: str, notice: m.ServerNotice) -> bool:
        """Send ``notice`` to the pages of ``client_id`` (from any thread); False if none is connected."""
        loop = self._loop
        targets = [c for c in list(self.channels) if c.client_id == client_id]
        if loop is None or not targets:
            return False
        text = notice.model_dump_json()
        for channel in targets:
            loop.call_soon_threadsafe(channel.put_notice, text)
        return True

    def frame(self, snap: Snapshot) -> str:
        state = self._view.state_response(snap)
        obs = snap.observation
        if obs.step != self._images_step or self._images is None:  # encoded once per step for everyone
            self._images = {"left": png_data_url(obs.left_image), "right": png_data_url(obs.right_image)}
            self._images_step = obs.step
        return m.StateMessage(**state.model_dump(), images=self._images).model_dump_json()


def _quietly(fn, *args) -> None:
    try:
        fn(*args)
    except Exception:  # noqa: BLE001 - a page going away must not raise
        log.exception("ending the replay of a page that left failed")


def _one_line(exc: Exception) -> str:
    if isinstance(exc, ValidationError):
        return validation_error_line(exc)
    text = str(exc).strip().splitlines()
    return " ".join(t.strip() for t in text[:3])[:300] if text else type(exc).__name__


def state_router(service: StudioService, view: StateView) -> APIRouter:
    router = APIRouter()

    @router.get("/api/health", response_model=m.HealthResponse)
    def health() -> m.HealthResponse:
        control = service.control
        return m.HealthResponse(ok=control.running, version=studio.__version__,
                                uptime_s=time.monotonic() - service.started_at,
                                control_running=control.running, viser_port=service.viser_port)

    @router.get("/api/config", response_model=m.ServerConfigResponse)
    def config() -> m.ServerConfigResponse:
        return m.ServerConfigResponse(
            viser_port=service.viser_port, viser_via_proxy=service.viser_via_proxy,
            token_required=service.token is not None, bed_height_range_cm=BED_HEIGHT_RANGE_CM,
            sources=list(SOURCES), keys=m.server_config_keys(), default_episode_steps=m.DEFAULT_EPISODE_STEPS)

    @router.get("/api/state", response_model=m.StateResponse)
    def get_state() -> m.StateResponse:
        return view.state_response()

    @router.get("/api/stats", response_model=m.LoopStats)
    def get_stats() -> m.LoopStats:
        stats = service.control.stats()
        return m.LoopStats(**stats, scene_updates_per_s=service.scene.updates_per_s)

    @router.post("/api/stats/reset", response_model=m.LoopStats)
    def reset_stats() -> m.LoopStats:
        """Start a new measurement window (returns the figures of the one that ended)."""
        stats = service.control.stats(reset=True)
        return m.LoopStats(**stats, scene_updates_per_s=service.scene.updates_per_s)

    @router.websocket("/ws/state")
    async def ws_state(ws: WebSocket) -> None:
        await ws.accept()
        try:
            page = client_id(ws.query_params.get("client_id"))
        except StudioServerError:
            page = None
        channel = _Channel(page)
        try:
            channel.put_frame(view.hub.frame(service.control.snapshot))
        except Exception:  # noqa: BLE001 - the hub's next frame will do
            pass
        view.hub.channels.add(channel)

        async def pump() -> None:
            while True:
                for text in await channel.next_messages():
                    await ws.send_text(text)

        sender = asyncio.create_task(pump())
        limiter = TokenBucket(STATE_CLIENT_RATE_PER_S, STATE_CLIENT_BURST)
        try:
            while True:
                message = await ws.receive()
                if message["type"] == "websocket.disconnect":
                    break
                if not limiter.allow():
                    continue
                raw = message.get("text") if message.get("text") is not None else message.get("bytes") or b""
                try:
                    if len(raw) > STATE_CLIENT_MAX_BYTES:
                        raise ValueError(f"message of {len(raw)} bytes; this socket takes only small "
                                         '{"type": "ping"} messages')
                    incoming = m.StateClientMessage.model_validate_json(raw)
                    if incoming.type == "review_seek":
                        if incoming.step is None:
                            raise ValueError("a review_seek message needs a step")
                        service.review.seek(incoming.step, page)
                        continue
                except (ValueError, StudioServerError) as exc:
                    await ws.send_text(m.ServerNotice(type="error", code="invalid_message",
                                                      error=_one_line(exc)).model_dump_json())
                    continue
                await ws.send_text(m.ServerNotice(type="pong").model_dump_json())
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass  # the client went away
        finally:
            view.hub.channels.discard(channel)
            sender.cancel()
            if page is not None and not any(c.client_id == page for c in view.hub.channels):
                await asyncio.to_thread(_quietly, service.review.client_left, page)

    return router
