"""Train & evaluate in headless Chromium: start a short training from the page, see its progress bar
move and the loss plot gain points, cancel it and see it cancelled; evaluate the shipped policy from
the policies list and see the success table. Every wait is for a state the page publishes."""

from __future__ import annotations

import pytest

from browser_support import BROWSER_MARKS, INVALID_REQUEST, browser, click, errors, open_page, wait_js
from studio.workflows.demo import record_scripted_episodes

__all__ = ["browser", "errors", "open_page"]  # fixtures used by the tests below

pytestmark = BROWSER_MARKS
TRAINING_MS = 300_000  # a loaded 2-core machine: imports, data loading and an epoch on one job thread


@pytest.fixture(scope="module")
def training_data(studio_server):
    """Two full scripted demonstrations in the served library."""
    library = studio_server.service.library
    record_scripted_episodes(library, 2, bed_heights_cm=(59.0, 71.0), seed=4)
    library.refresh()
    return library


def _open_jobs(page) -> None:
    click(page, "#tab-jobs")
    wait_js(page, "document.body.dataset.view === 'jobs' && "
                  "parseInt(document.getElementById('policies-table').dataset.count || '0') >= 1 && "
                  "document.getElementById('jobs-table').dataset.live === 'true'", "the policies list and the jobs socket")


def test_train_from_the_page_watch_it_learn_and_cancel_it(open_page, training_data, errors):
    errors.expect(INVALID_REQUEST)
    page = open_page()
    _open_jobs(page)
    page.evaluate("(() => { const r = document.querySelector('input[name=recipe][value=scratch]');"
                  " r.checked = true; r.dispatchEvent(new Event('change')); })()")
    page.evaluate("document.querySelector('#train-card details').open = true")  # the advanced options
    # a form the server refuses leaves no plan behind and nothing to start
    page.fill("#train-epochs", "0")
    page.locator("#train-epochs").dispatch_event("change")
    wait_js(page, "document.getElementById('train-plan').dataset.refused === 'true' && "
                  "document.getElementById('train-start-button').disabled", "the refused form's plan and Start disabled")
    assert "cannot start" in page.locator("#train-plan").inner_text()
    page.fill("#train-epochs", "50")
    page.locator("#train-epochs").dispatch_event("change")
    wait_js(page, "document.getElementById('train-plan').dataset.episodes === '2' && "
                  "document.getElementById('train-plan').dataset.epochs === '50' && "
                  "document.getElementById('train-plan').dataset.refused === 'false' && "
                  "!document.getElementById('train-start-button').disabled", "the plan: two episodes, 50 epochs")
    assert "training loss" in page.locator("#train-plan").inner_text()  # no validation: the loss named for what it is
    click(page, "#train-start-button")
    wait_js(page, "!!document.getElementById('job-card').dataset.job", "the new job selected")
    job_id = page.eval_on_selector("#job-card", "el => el.dataset.job")
    row = f"#jobs-table tr[data-id='{job_id}']"
    wait_js(page, f"document.querySelector(\"{row}\").dataset.state === 'running'", "the job running", TRAINING_MS)
    wait_js(page, f"document.querySelector(\"{row} progress\").value > 0", "its progress bar to move", TRAINING_MS)
    wait_js(page, "parseInt(document.getElementById('plot-loss').dataset.points) >= 1", "a point on the loss plot",
            TRAINING_MS)
    click(page, f"{row} button[data-action=cancel]")
    wait_js(page, f"document.querySelector(\"{row}\").dataset.state === 'cancelled'", "the job cancelled")
    wait_js(page, f"!!document.querySelector(\"{row} button[data-action=resume]\")", "a Resume button")


def test_evaluate_the_shipped_policy_from_the_page_and_see_table_one(open_page, training_data):
    page = open_page()
    _open_jobs(page)
    page.fill("#eval-trials", "1")
    click(page, "#policies-table tr[data-path$='sknet_dagger.pt'] button[data-action=evaluate]")
    wait_js(page, "!!document.getElementById('job-card').dataset.job && "
                  "!document.getElementById('eval-box').hidden", "the evaluation job selected")
    wait_js(page, "document.getElementById('eval-table').dataset.rows === '6'", "the six-height success table",
            TRAINING_MS)
    summary = page.locator("#eval-summary").inner_text()
    assert "known: reaching" in summary and "unknown: reaching" in summary
    assert page.locator("#plot-eval canvas").count() >= 1  # the bar chart
