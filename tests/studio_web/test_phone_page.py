"""The phone page in headless Chromium: DeviceOrientation -> one-segment pose frames over a real WebSocket."""

from __future__ import annotations

import json
import shutil
import time
from http import HTTPStatus
from pathlib import Path

import numpy as np
import pytest

from loopback_ws import LoopbackServer
from waiting import wait_until

from studio.sim.world import INITIAL_JOINT_ANGLES_RAD
from studio.server.messages.pose import parse_client_message
from studio.server.routes.pose_ws import receive_pose_message
from studio.teleop.exceptions import PoseMessageError
from studio.teleop.retarget import quat_to_matrix

pytestmark = pytest.mark.browser

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
PHONE_HTML = Path(__file__).resolve().parents[2] / "studio_web" / "phone.html"


class PhoneServer(LoopbackServer):
    """Serves phone.html at /phone and a pose stream at /ws/pose on one loopback port."""

    def __init__(self) -> None:
        super().__init__()
        self.received: list[tuple[float, str]] = []
        self.ws_paths: list[str] = []
        self.error_to_send: str | None = None

    def process_request(self, connection, request):
        if request.path.startswith("/ws/pose"):
            self.ws_paths.append(request.path)
            return None
        if request.path.split("?")[0] == "/phone":
            response = connection.respond(HTTPStatus.OK, PHONE_HTML.read_text())
            response.headers["Content-Type"] = "text/html; charset=utf-8"
            return response
        return connection.respond(HTTPStatus.NOT_FOUND, "not found\n")

    async def handler(self, ws) -> None:
        async for raw in ws:
            self.received.append((time.monotonic(), raw))
            try:
                msg = receive_pose_message(self.source, raw)
                if getattr(msg, "type", "") == "calibrate":
                    await ws.send(json.dumps({"type": "status", "code": "calibrated", "error": "",
                                              "detail": self.source.status}))
            except PoseMessageError as exc:
                await ws.send(json.dumps({"type": "error", "code": "invalid", "error": str(exc)}))
            if self.error_to_send:
                await ws.send(json.dumps({"type": "error", "code": "not_owner", "error": self.error_to_send}))
                self.error_to_send = None

    def frames(self) -> list[dict]:
        return [json.loads(raw) for _, raw in self.received]


@pytest.fixture(scope="module")
def browser():
    playwright_api = pytest.importorskip("playwright.sync_api")
    if not Path(CHROMIUM).exists():
        pytest.skip("needs /usr/bin/chromium")
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield browser
        browser.close()


def orient(page, alpha: float, beta: float, gamma: float) -> None:
    page.evaluate("([a, b, g]) => window.dispatchEvent(new DeviceOrientationEvent('deviceorientation', "
                  "{alpha: a, beta: b, gamma: g}))", [alpha, beta, gamma])


def test_phone_streams_one_segment_calibrates_and_shows_server_errors(browser):
    with PhoneServer() as server:
        page = browser.new_page()
        page.goto(f"http://127.0.0.1:{server.port}/phone?client_id=phone-test-1&token=t0k")
        page.click("#start")
        wait_until(lambda: server.ws_paths, period_s=0.02)
        assert "client_id=phone-test-1" in server.ws_paths[0] and "token=t0k" in server.ws_paths[0]

        # the phone flat, screen up, its top pointing 30° west of north (any heading will do)
        orient(page, 30, 0, 0)
        wait_until(lambda: len(server.received) >= 3, period_s=0.02)
        page.wait_for_function("!document.getElementById('calibrate').disabled")
        page.click("#calibrate")
        wait_until(lambda: server.source.status["calibrated"], period_s=0.02)
        page.wait_for_function("document.getElementById('calibrated').textContent === 'yes'")

        # tilt the phone's top up by 40° for about a second
        orient(page, 30, 40, 0)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            orient(page, 30, 40 + 1e-3 * (time.monotonic() - t0), 0)
            time.sleep(0.005)
        n_before = len(server.received)
        time.sleep(0.3)  # no new readings: heartbeats keep the stream fresh at >= 10 Hz
        assert len(server.received) - n_before >= 2

        frames = server.frames()
        poses = [f for f in frames if f.get("type") != "calibrate"]
        calibrate_at = frames.index({"type": "calibrate"})
        assert calibrate_at > 0 and "segments" in frames[calibrate_at - 1]
        for f in poses:  # valid protocol messages with only the chosen segment
            assert list(parse_client_message(json.dumps(f)).segments) == ["RightHand"]
        assert [f["seq"] for f in poses] == list(range(len(poses)))
        # at most 60 Hz over the busiest second
        times = np.array([t for t, raw in server.received if "segments" in raw])
        busiest = max(int(np.sum((times >= t) & (times < t + 1.0))) for t in times)
        assert busiest <= 62

        # the motion since calibration, in the mocap world: forward (+z) tipped up toward +y by 40°
        reference = np.asarray(frames[calibrate_at - 1]["segments"]["RightHand"])
        latest = np.asarray(poses[-1]["segments"]["RightHand"])
        delta = quat_to_matrix(latest) @ quat_to_matrix(reference).T
        forward = delta @ np.array([0.0, 0.0, 1.0])
        assert forward == pytest.approx([0.0, np.sin(np.radians(40)), np.cos(np.radians(40))], abs=2e-3)

        # which through retargeting moves only the right wrist
        moved = np.flatnonzero(np.abs(server.source.command(None).as_array() - INITIAL_JOINT_ANGLES_RAD) > 1e-4)
        assert set(moved.tolist()) <= {12, 13} and moved.size

        # a server error reply is shown on the page
        server.error_to_send = "another browser holds control"
        orient(page, 30, 10, 0)
        page.wait_for_function("document.getElementById('error').textContent.includes('another browser holds control')")

        # switching the segment streams the new one (and asks for a calibration)
        page.select_option("#segment", "LeftHand")
        orient(page, 30, 12, 0)
        wait_until(lambda: "LeftHand" in server.received[-1][1], period_s=0.02)
        assert "press Calibrate" in page.inner_text("#calibrated")
        page.close()


def test_phone_message_logic_matches_the_pose_stream_frame(browser):
    """The page's alpha/beta/gamma -> wxyz: W3C Z-X'-Y'' Earth rotation, turned to the mocap world."""
    with PhoneServer() as server:
        page = browser.new_page()
        page.goto(f"http://127.0.0.1:{server.port}/phone")
        # a phone standing upright, screen toward the operator, top up, facing north-east:
        # its back (-z) points forward, so forward is the heading and the screen normal faces -z (mocap)
        q = page.evaluate("() => { const p = window.phonePose; const e = p.deviceQuaternion(-45, 90, 0);"
                          " return p.mocapQuaternion(e, p.headingRad(e)); }")
        rot = quat_to_matrix(np.asarray(q))
        assert rot @ np.array([0.0, 1.0, 0.0]) == pytest.approx([0, 1, 0], abs=1e-9)  # phone top = up
        assert rot @ np.array([0.0, 0.0, -1.0]) == pytest.approx([0, 0, 1], abs=1e-9)  # phone back = forward
        assert rot @ np.array([1.0, 0.0, 0.0]) == pytest.approx([-1, 0, 0], abs=1e-9)  # phone right = operator's right
        assert page.evaluate("() => window.phonePose.clientId").startswith("phone-")
        assert page.evaluate("() => window.phonePose.wsUrl()").startswith(f"ws://127.0.0.1:{server.port}/ws/pose?")
        page.close()
