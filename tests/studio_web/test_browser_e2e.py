"""End to end in headless Chromium: the page, the 3D view, the keys, recording, watching, taking over, the API docs.

Each test opens its own page, so one slow step cannot fail the others. Every wait is for a
state the app publishes (a ``data-*`` attribute, the server's state, a DOM node that stays),
never for a toast or a fixed time, and names what it waited for. Any uncaught page error or
console error fails the test that caused it, unless that test declares the message it expects.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from PIL import Image

from studio.episodes.library import EpisodeLibrary
from browser_support import (BROWSER_MARKS, CANVAS_READY_MS, REFUSED_REQUEST, STATE_MS, browser, click, errors,
                             focus_3d_view, focus_page, open_page, wait_js, wait_mode)
from waiting import poll, wait_until

__all__ = ["browser", "errors", "open_page"]  # fixtures used by the tests below

pytestmark = BROWSER_MARKS


def _state(api) -> dict:
    return api.get("/api/state").json()


def test_the_page_connects_and_draws_the_scene_and_the_eyes(open_page, studio_api, tmp_path):
    page = open_page()
    box = page.locator("#viser-frame").bounding_box()

    def view_pixels():
        from playwright.sync_api import TimeoutError as PlaywrightTimeout

        shot = tmp_path / "view.png"
        try:  # a screenshot waits for a frame, which a tab compiling shaders may not draw for a while
            page.screenshot(path=str(shot), clip=box, timeout=30_000)
        except PlaywrightTimeout:
            return np.zeros((1, 3))
        return np.asarray(Image.open(shot).convert("RGB")).reshape(-1, 3)

    def distinct_colours(pixels):
        return len(np.unique(pixels // 16, axis=0))

    # the 3D view shows a scene, not a blank
    pixels = poll(view_pixels, lambda p: distinct_colours(p) > 40, timeout_s=CANVAS_READY_MS / 1000, period_s=0)
    assert pixels.std() > 10 and distinct_colours(pixels) > 40
    wait_js(page, "document.getElementById('eye-left').src.startsWith('data:image/png') && "
                "document.getElementById('eye-right').src.startsWith('data:image/png')", "both eye images")
    wait_until(lambda: _state(studio_api)["viewers"]["pages"] >= 1, timeout_s=30, what="the server counts the page")


def test_the_impedance_key_toggles_on_the_page_and_in_the_3d_view(open_page, studio_api):
    page = open_page()
    assert page.eval_on_selector("#mode-badge", "el => el.dataset.mode") == "soft"
    focus_page(page)
    page.keyboard.press("H")
    wait_mode(page, "hard")
    assert _state(studio_api)["impedance_mode"] == "hard"
    # the same key inside the 3D view (a viser hotkey command)
    focus_3d_view(page)
    page.keyboard.press("H")
    wait_mode(page, "soft")
    assert _state(studio_api)["operator_mode"] == "soft"


def test_the_help_key_opens_and_closes_the_overlay_without_a_page_error(open_page, errors):
    page = open_page()
    focus_page(page)
    for _ in range(2):
        page.keyboard.press("?")
        wait_js(page, "!document.getElementById('help-overlay').hidden", "the help overlay to open")
        assert "toggle soft / hard impedance" in page.locator("#help-keys").inner_text()
        page.keyboard.press("Escape")
        wait_js(page, "document.getElementById('help-overlay').hidden", "the help overlay to close")
    page.keyboard.press("?")
    page.keyboard.press("?")  # the key toggles it closed again
    wait_js(page, "document.getElementById('help-overlay').hidden", "the second ? to close the overlay")
    page.keyboard.press("?")
    page.mouse.click(5, 5)  # outside the box, on the dimmed page
    wait_js(page, "document.getElementById('help-overlay').hidden", "a click outside to close the overlay")
    assert not errors.seen  # the defect this guards: every press of ? threw


def test_recording_with_the_keys_lands_in_the_library(open_page, studio_api, studio_server):
    page = open_page()
    click(page, "#take-control")
    wait_js(page, "document.getElementById('control-status').dataset.state === 'mine'", "this page to hold control")
    # a step count that is not a whole number is refused on the page: nothing starts
    page.fill("#record-steps", "2.5")
    focus_page(page)
    page.keyboard.press("R")
    wait_js(page, "document.getElementById('last-message').textContent.includes('steps must be a whole number')",
            "the refused step count")
    assert not _state(studio_api)["recording"]
    click(page, "#record-until-stop")
    assert page.locator("#record-until-stop").is_checked()
    focus_page(page)
    page.keyboard.press("R")
    wait_js(page, "document.getElementById('rec-badge').dataset.recording === 'true'", "the REC badge")
    wait_until(lambda: _state(studio_api)["recording_state"]["steps"] >= 12, timeout_s=30,
               what="12 recorded steps")
    page.keyboard.press("S")
    wait_js(page, "document.getElementById('rec-badge').dataset.recording === 'false'", "recording to stop")
    wait_js(page, "document.getElementById('rec-detail').dataset.lastEpisode !== ''", "the saved episode's id")
    episode_id = page.eval_on_selector("#rec-detail", "el => el.dataset.lastEpisode")
    with EpisodeLibrary(studio_server.config.data_dir) as library:
        episode = library.get(episode_id)
    assert episode.steps >= 12 and episode.source == "gizmo"
    click(page, "#release-control")
    wait_js(page, "document.getElementById('control-status').dataset.state === 'free'", "control to be free")


HOLDER = "cpytestholder01"


def test_a_watcher_is_refused_in_the_page_and_in_the_3d_view(open_page, studio_api, errors):
    errors.expect(REFUSED_REQUEST)
    studio_api.post("/api/control/take", json={"client_id": HOLDER, "label": "another operator"}).raise_for_status()
    page = open_page(width=640, height=400, canvas_state="attached")
    wait_js(page, "document.getElementById('control-status').dataset.state === 'other'", "this page to watch")
    before = _state(studio_api)["control"]["refused_actions"]
    # the key on the page: the server refuses it, and the page keeps the message after its toast
    focus_page(page)
    page.keyboard.press("H")
    wait_js(page, "document.getElementById('last-message').textContent.includes('you are watching')",
          "the page to keep the refusal's message")
    # the key in the 3D view reaches the server as a viser hotkey and is refused there too
    focus_3d_view(page)
    page.keyboard.press("H")
    state = wait_until(lambda: (s := _state(studio_api))["control"]["refused_actions"] >= before + 2 and s,
                       timeout_s=STATE_MS / 1000, what="the server to refuse both key presses")
    assert "you are watching" in state["control"]["last_refusal"]
    assert state["operator_mode"] == "soft" and state["control"]["holder"] == HOLDER
    wait_js(page, f"Number(document.getElementById('control-status').dataset.refused) >= {before + 2}",
          "the page to show the refusals count")


def test_taking_over_from_another_holder_hands_this_page_control(open_page, studio_api):
    studio_api.post("/api/control/take", json={"client_id": HOLDER, "label": "another operator"}).raise_for_status()
    page = open_page(width=640, height=400, canvas_state="attached")
    wait_js(page, "document.getElementById('control-status').dataset.state === 'other'", "this page to watch")
    assert page.locator("#take-control").inner_text() == "Take over"
    page.once("dialog", lambda dialog: dialog.accept())  # "Take over control from ...?"
    click(page, "#take-control")
    wait_js(page, "document.getElementById('control-status').dataset.state === 'mine'", "this page to hold control")
    refused = studio_api.post("/api/mode", json={"mode": "hard"}, headers={"X-Studio-Client": HOLDER})
    assert refused.status_code == 409 and "you are watching" in refused.json()["error"]
    focus_page(page)
    page.keyboard.press("H")
    wait_mode(page, "hard")


def test_the_api_docs_render_without_the_internet(browser, studio_server, errors):
    context = browser.new_context()
    page = context.new_page()
    errors.watch(page)
    outside = []

    def only_loopback(route):
        if re.match(r"https?://127\.0\.0\.1[:/]", route.request.url):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    page.route("**/*", only_loopback)
    try:
        page.goto(studio_server.url + "/api/docs")
        page.locator(".opblock-summary-path", has_text="/api/state").first.wait_for(timeout=STATE_MS)
        assert page.locator(".opblock").count() > 10
        assert not outside, f"the docs page asked outside this machine: {outside}"
    finally:
        context.close()


def test_the_pose_line_names_the_sender_that_drives(open_page, studio_api, studio_server):
    import json as _json

    from websockets.sync.client import connect

    from studio.sim.world import INITIAL_JOINT_ANGLES_RAD
    from studio.teleop.retarget import joint_angles_to_segments

    page = open_page()
    assert studio_api.post("/api/source", json={"source": "pose_stream"}).status_code == 200
    url = studio_server.ws_url("/ws/pose")
    url += ("&" if "?" in url else "?") + "client_id=suit-7"
    segments = {k: [float(v) for v in q] for k, q in joint_angles_to_segments(INITIAL_JOINT_ANGLES_RAD).items()}
    try:
        with connect(url, open_timeout=5) as ws:
            ws.send(_json.dumps({"t": 0.0, "seq": 1, "segments": segments}))
            ws.send('{"type": "calibrate"}')
            wait_js(page, "document.getElementById('pose-status').textContent.includes('driven by suit-7') && "
                          "document.getElementById('pose-status').textContent.includes(' calibrated')",
                    "the pose line to name the sender suit-7, calibrated")
        wait_js(page, "!document.getElementById('pose-status').textContent.includes('driven by')",
                "the pose line to drop the sender once it left")
    finally:
        studio_api.post("/api/source", json={"source": "gizmo"})
