"""End to end in headless Chromium: the page, the 3D view, the impedance key, a recorded episode."""

import os

import httpx
import numpy as np
import pytest
from PIL import Image

from waiting import poll

from studio.episodes.library import EpisodeLibrary

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run"]

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="needs Debian chromium at /usr/bin/chromium")]


@pytest.fixture(scope="module")
def server(studio_server):
    return studio_server


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


def _open_page(browser, server, width=1000, height=640, canvas_state="visible"):
    # small viewports: swiftshader renders on the CPU, and the cost grows with the pixels
    page = browser.new_context(viewport={"width": width, "height": height}).new_page()
    page.goto(server.page_url())
    page.wait_for_function("document.getElementById('mode-badge').dataset.mode !== undefined", timeout=20_000)
    # a readiness wait, not a speed check: the first software-WebGL canvas of a cold clean-clone run once
    # took over 60 s on the 2-core machine
    page.frame_locator("#viser-frame").locator("canvas").first.wait_for(state=canvas_state, timeout=150_000)
    return page


def _mode_badge(page) -> str:
    return page.eval_on_selector("#mode-badge", "el => el.dataset.mode")


def _wait_mode(page, mode: str, timeout_ms: int = 15_000) -> None:
    page.wait_for_function(f"document.getElementById('mode-badge').dataset.mode === '{mode}'", timeout=timeout_ms)


def _focus_3d_view(page) -> None:
    box = page.locator("#viser-frame").bounding_box()
    page.locator("#viser-frame").click(position={"x": box["width"] * 0.5, "y": box["height"] - 20})  # the floor
    assert page.evaluate("document.activeElement.tagName") == "IFRAME"


# A refusal shows for a few seconds (a toast, a viser notification). A tab busy compiling software-WebGL
# shaders may draw no frame for longer than that, and Playwright's visibility waits poll on frames, so the
# message could come and go unseen: a MutationObserver (a microtask, no frame needed) notes it instead.
_WATCH_FOR_TEXT = """([needle, rootId]) => {
  window.__seenText = false;
  const holds = (node) => node && node.textContent && node.textContent.includes(needle);
  new MutationObserver((mutations) => {
    if (mutations.some((m) => holds(m.target) || [...m.addedNodes].some(holds))) window.__seenText = true;
  }).observe(rootId ? document.getElementById(rootId) : document.body,
              { childList: true, subtree: true, characterData: true });
}"""


def _watch_for_text(frame, needle: str, root_id: str | None = None) -> None:
    frame.evaluate(_WATCH_FOR_TEXT, [needle, root_id])


def _wait_seen_text(frame, timeout_ms: int) -> None:
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    try:
        frame.wait_for_function("window.__seenText === true", polling=100, timeout=timeout_ms)
    except PlaywrightTimeout:
        # say where the key went, for the next time this fails on a loaded machine
        focused = frame.page.evaluate("document.activeElement && document.activeElement.tagName")
        raise AssertionError(f"the message never appeared in {frame.url[:60]!r}; the page's focus: {focused}") from None


def _api(server) -> httpx.Client:
    return httpx.Client(base_url=server.url, headers=server.auth_headers(), timeout=15.0)


def test_operator_session_in_a_real_browser(server, browser, tmp_path):
    page = _open_page(browser, server)
    api = _api(server)

    # the 3D view is drawn: the viser canvas shows a scene, not a blank
    box = page.locator("#viser-frame").bounding_box()

    def view_pixels():
        shot = tmp_path / "view.png"
        page.screenshot(path=str(shot), clip=box, timeout=30_000)
        return np.asarray(Image.open(shot).convert("RGB")).reshape(-1, 3)

    def distinct_colours(pixels):
        return len(np.unique(pixels // 16, axis=0))

    pixels = poll(view_pixels, lambda p: distinct_colours(p) > 40, timeout_s=30, period_s=0)
    assert pixels.std() > 10 and distinct_colours(pixels) > 40
    # eye cameras are live on the page
    page.wait_for_function("document.getElementById('eye-left').src.startsWith('data:image/png')")

    # the impedance key on the page
    assert _mode_badge(page) == "soft"
    page.keyboard.press("H")
    _wait_mode(page, "hard")
    assert api.get("/api/state").json()["impedance_mode"] == "hard"

    # the same key inside the 3D view (a viser hotkey command)
    _focus_3d_view(page)
    page.keyboard.press("H")
    _wait_mode(page, "soft")

    # the help overlay lists the keys
    page.locator("#topbar h1").click()
    page.keyboard.press("?")
    assert page.locator("#help-overlay").is_visible()
    assert "toggle soft / hard impedance" in page.locator("#help-keys").inner_text()
    page.keyboard.press("Escape")
    assert not page.locator("#help-overlay").is_visible()

    # take control; a second browser only watches, in its page and in its 3D view
    page.locator("#take-control").click()
    page.wait_for_function("document.getElementById('control-status').dataset.state === 'mine'")
    # freeze the operator's tab meanwhile: two software-rendered 3D views on two shared cores crawl
    operator_tab = page.context.new_cdp_session(page)
    operator_tab.send("Page.setWebLifecycleState", {"state": "frozen"})
    watcher = _open_page(browser, server, width=560, height=360, canvas_state="attached")
    poll(lambda: api.get("/api/state").json()["viewers"]["views_3d"] >= 2, timeout_s=30, period_s=0.1)
    watcher.wait_for_function("document.getElementById('control-status').dataset.state === 'other'")
    # (focus by script, not clicks: the watcher's tab is busy compiling its 3D view's shaders)
    watcher.evaluate("document.activeElement && document.activeElement.blur()")
    _watch_for_text(watcher.main_frame, "you are watching", root_id="toasts")
    watcher.keyboard.press("H")
    _wait_seen_text(watcher.main_frame, timeout_ms=30_000)
    view_3d = watcher.locator("#viser-frame").element_handle().content_frame()
    _watch_for_text(view_3d, "you are watching")
    watcher.evaluate("document.getElementById('viser-frame').focus()")
    assert watcher.evaluate("document.activeElement.tagName") == "IFRAME"
    watcher.keyboard.press("H")
    # the 3D view's hotkey reached the server, which refused it with a notification in that view
    _wait_seen_text(view_3d, timeout_ms=30_000)
    assert api.get("/api/state").json()["operator_mode"] == "soft"
    watcher.context.close()
    operator_tab.send("Page.setWebLifecycleState", {"state": "active"})
    assert _mode_badge(page) == "soft"
    # ...while the holder's 3D view is paired with its page and still drives
    _focus_3d_view(page)
    page.keyboard.press("H")
    _wait_mode(page, "hard")

    # record a short episode with the keys and find it in the episode index
    page.locator("#topbar h1").click()
    page.locator("#record-until-stop").check()
    page.locator("#topbar h1").click()
    page.keyboard.press("R")
    page.wait_for_function("document.getElementById('rec-badge').dataset.recording === 'true'", timeout=15_000)
    poll(lambda: api.get("/api/state").json()["recording_state"]["steps"] >= 12, timeout_s=20, period_s=0.1)
    page.keyboard.press("S")
    page.wait_for_function("document.getElementById('rec-badge').dataset.recording === 'false'", timeout=20_000)
    page.wait_for_function("document.getElementById('rec-detail').dataset.lastEpisode !== ''", timeout=15_000)
    episode_id = page.eval_on_selector("#rec-detail", "el => el.dataset.lastEpisode")
    with EpisodeLibrary(server.config.data_dir) as library:
        episode = library.get(episode_id)
    assert episode.steps >= 12 and episode.source == "gizmo"

    page.locator("#release-control").click()
    page.wait_for_function("document.getElementById('control-status').dataset.state === 'free'")
    page.context.close()
    api.close()
