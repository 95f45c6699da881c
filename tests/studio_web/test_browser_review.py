"""The Episodes view in headless Chromium: two scripted episodes recorded through the studio, filtered
to one, scrubbed to step 100 (the eye image and every plot's cursor follow), marked a failure with the
key, the label kept across a reload, trashed and restored from the page, the REVIEW banner shown and
the live robot held still while the episode is replayed in the 3D view.

Every wait is for a state the page or the server publishes (see browser_support)."""

from __future__ import annotations

import pytest

from browser_support import BROWSER_MARKS, STATE_MS, browser, click, errors, focus_3d_view, focus_page, open_page, wait_js
from waiting import wait_until

__all__ = ["browser", "errors", "open_page"]  # fixtures used by the tests below

pytestmark = BROWSER_MARKS
STEPS = 120


def _state(api) -> dict:
    return api.get("/api/state").json()


@pytest.fixture(scope="module")
def two_episodes(studio_server):
    """Two scripted demonstrations recorded through the server, at 59 and 71 cm (ids in that order)."""
    import httpx

    ids = []
    with httpx.Client(base_url=studio_server.url, headers=studio_server.auth_headers(), timeout=30.0) as api:
        for bed in (59.0, 71.0):
            assert api.post("/api/bed_height", json={"bed_height_cm": bed}).status_code == 200
            assert api.post("/api/source", json={"source": "scripted"}).status_code == 200
            assert api.post("/api/record/start", json={"max_steps": STEPS}).status_code == 200
            done = wait_until(lambda: (s := _state(api))["recording"] is False and s["recording_state"]["steps"] >= STEPS
                              and s, timeout_s=120, what=f"a {STEPS}-step scripted episode at {bed} cm")
            ids.append(done["recording_state"]["last_episode_id"])
        api.post("/api/source", json={"source": "gizmo"})
        api.post("/api/bed_height", json={"bed_height_cm": 65.0})
    return ids


def _open_episodes(page) -> None:
    click(page, "#tab-episodes")
    wait_js(page, "document.body.dataset.view === 'episodes' && "
                  "parseInt(document.getElementById('episodes-table').dataset.loaded || '0') > 0", "the episodes table")


def _filter_to_low_bed(page) -> None:
    page.fill("#f-bed-max", "62")
    page.locator("#f-bed-max").dispatch_event("change")
    wait_js(page, "document.getElementById('episodes-table').dataset.total === '1'", "the filter to leave one episode")


def _select(page, episode_id: str) -> None:
    page.locator(f"#episodes-table tr[data-id='{episode_id}']").dispatch_event("click")
    wait_js(page, f"document.getElementById('review-card').dataset.episode === '{episode_id}' && "
                  "document.getElementById('review-left').dataset.step === '0'", f"episode {episode_id} opened")


def test_review_scrub_label_with_a_key_and_keep_it_across_a_reload(open_page, studio_api, two_episodes):
    low, high = two_episodes
    page = open_page()
    click(page, "#take-control")
    wait_js(page, "document.getElementById('control-status').dataset.state === 'mine'", "this page to hold control")
    _open_episodes(page)
    _filter_to_low_bed(page)
    assert page.locator("#episodes-table tbody tr").evaluate_all("rows => rows.map(r => r.dataset.id)") == [low]
    _select(page, low)

    # the replay: REVIEW on the page, the live robot held
    wait_js(page, f"document.body.dataset.review === '{low}' && !document.getElementById('review-banner').hidden",
            "the REVIEW banner")
    held = wait_until(lambda: (s := _state(studio_api))["held_for"] and s, timeout_s=STATE_MS / 1000,
                      what="the server to hold the live robot")
    assert held["review"]["episode_id"] == low

    # scrub to step 100: the image, every plot's cursor and the 3D replay follow
    page.evaluate("(() => { const s = document.getElementById('review-step'); s.value = '100';"
                  " s.dispatchEvent(new Event('input')); })()")
    wait_js(page, "document.getElementById('review-left').dataset.step === '100' && "
                  "document.getElementById('review-right').dataset.step === '100'", "the eye images at step 100")
    wait_js(page, "['plot-angles', 'plot-torques', 'plot-wrist'].every(id => "
                  "document.getElementById(id).dataset.cursorStep === '100')", "the plot cursors at step 100")
    wait_until(lambda: _state(studio_api)["review"]["step"] == 100, timeout_s=STATE_MS / 1000,
               what="the 3D replay at step 100")

    # mark it a failure with the key (on the page), then step with the arrow inside the 3D view
    focus_page(page)
    page.keyboard.press("N")
    wait_js(page, "document.getElementById('labels').dataset.success === 'no'", "the failure label on the page")
    focus_3d_view(page)
    page.keyboard.press("ArrowRight")
    wait_js(page, "document.getElementById('review-step').dataset.step === '101'",
            "the 3D view's arrow hotkey to step the page's timeline")
    summary = studio_api.get(f"/api/episodes/{low}").json()["summary"]
    assert summary["labels"]["success"] is False

    # after a reload the label is kept, and leaving the page ended the replay
    page.reload()
    wait_js(page, "document.getElementById('conn-status').className === 'conn-up'", "the page to reconnect")
    wait_until(lambda: _state(studio_api)["held_for"] is None, timeout_s=STATE_MS / 1000,
               what="the replay to end with the page that started it")
    _open_episodes(page)
    _select(page, low)
    wait_js(page, "document.getElementById('labels').dataset.success === 'no'", "the failure label after a reload")
    row = page.locator(f"#episodes-table tr[data-id='{low}'] td").nth(7).inner_text()
    assert row == "no"


def test_trash_and_restore_from_the_page(open_page, studio_api, two_episodes):
    low, high = two_episodes
    page = open_page()
    _open_episodes(page)
    _select(page, low)
    _select(page, high)  # switching episodes redraws the plots without a page error (the fixture checks)
    click(page, "#label-trash")
    wait_js(page, "document.getElementById('labels').dataset.deleted === 'true'", "the episode trashed")
    wait_js(page, f"!document.querySelector(\"#episodes-table tr[data-id='{high}']\")", "its row gone from the list")
    assert studio_api.get(f"/api/episodes/{high}").json()["summary"]["deleted"] is True
    click(page, "#label-undo")
    wait_js(page, "document.getElementById('labels').dataset.deleted === 'false'", "undo to restore it")
    wait_js(page, f"!!document.querySelector(\"#episodes-table tr[data-id='{high}']\")", "its row back in the list")
    assert studio_api.get(f"/api/episodes/{high}").json()["summary"]["deleted"] is False
    help_text = page.evaluate("document.getElementById('help-keys').innerText")
    assert "mark failure" in help_text and "next episode" in help_text
