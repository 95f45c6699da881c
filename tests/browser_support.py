"""Headless Chromium for the page tests: the browser, page errors, opening the studio page, waits
on published states, focus and clicks by script (imported by tests/studio_web, not collected)."""

from __future__ import annotations

import os
import re

import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run"]
# readiness bounds, not speed checks: a loaded 2-core CI machine compiles the 3D view's
# software-WebGL shaders for tens of seconds (a cold clean-clone run once took over 60 s)
PAGE_READY_MS = 90_000
CANVAS_READY_MS = 150_000
STATE_MS = 30_000
# a refused request (409) is logged by Chromium as a failed resource load
REFUSED_REQUEST = re.compile(r"Failed to load resource: the server responded with a status of 409")
# ... and a form the server refused (422)
INVALID_REQUEST = re.compile(r"Failed to load resource: the server responded with a status of 422")

BROWSER_MARKS = [pytest.mark.browser,
                 pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="needs Debian chromium at /usr/bin/chromium")]


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


class PageErrors:
    """Uncaught exceptions and console errors of the pages a test opened."""

    def __init__(self) -> None:
        self.seen: list[str] = []
        self.expected: list[re.Pattern] = []

    def watch(self, page) -> None:
        page.on("pageerror", lambda exc: self.seen.append(f"page error: {exc}"))
        page.on("console", lambda msg: self.seen.append(f"console error: {msg.text}") if msg.type == "error" else None)

    def expect(self, pattern: re.Pattern) -> None:
        self.expected.append(pattern)

    def unexpected(self) -> list[str]:
        return [e for e in self.seen if not any(p.search(e) for p in self.expected)]


@pytest.fixture()
def errors():
    errors = PageErrors()
    yield errors
    assert not errors.unexpected(), f"the page reported errors: {errors.unexpected()}"


@pytest.fixture()
def open_page(browser, studio_server, errors):
    """Open the studio page (its own browser context) and wait until it is connected and shows the
    3D view; every page is closed after the test."""
    contexts = []

    def open_(width=1000, height=640, canvas_state="visible"):
        # small viewports: swiftshader renders on the CPU, and the cost grows with the pixels
        context = browser.new_context(viewport={"width": width, "height": height})
        contexts.append(context)
        page = context.new_page()
        errors.watch(page)
        page.goto(studio_server.page_url())
        wait_js(page, "document.getElementById('conn-status').className === 'conn-up' && "
                    "document.getElementById('mode-badge').dataset.mode !== undefined",
              "the page connected to /ws/state and showed the mode", PAGE_READY_MS)
        page.frame_locator("#viser-frame").locator("canvas").first.wait_for(state=canvas_state,
                                                                          timeout=CANVAS_READY_MS)
        return page

    yield open_
    for context in contexts:
        context.close()


def wait_js(page, expression: str, what: str, timeout_ms: int = STATE_MS) -> None:
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    try:
        page.wait_for_function(expression, polling=100, timeout=timeout_ms)
    except PlaywrightTimeout:
        focused = page.evaluate("document.activeElement && document.activeElement.tagName")
        raise AssertionError(f"waited {timeout_ms / 1000:.0f} s for: {what} (the page's focus: {focused})") from None


def wait_mode(page, mode: str) -> None:
    wait_js(page, f"document.getElementById('mode-badge').dataset.mode === '{mode}'", f"the mode badge to say {mode}")


# Focus and clicks by script, not by mouse: Playwright's mouse actions wait for the element to be
# "stable" over animation frames, and a tab compiling its 3D view's shaders may draw none for long.
# The keys are real key events either way.
def focus_page(page) -> None:
    page.evaluate("document.activeElement && document.activeElement.blur(); window.focus()")
    assert page.evaluate("document.activeElement.tagName") == "BODY"


def focus_3d_view(page) -> None:
    page.evaluate("document.getElementById('viser-frame').focus()")
    assert page.evaluate("document.activeElement.tagName") == "IFRAME"


def click(page, selector: str) -> None:
    page.locator(selector).dispatch_event("click")


