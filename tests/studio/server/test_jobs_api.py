"""Train and evaluate through the API of a real server on loopback: the train form's plan and its
refusals, a real 2-epoch training job whose checkpoint joins the policies list, cancel and resume,
an evaluation job of the shipped policy with its table and plots, and /ws/jobs events."""

from __future__ import annotations

import json

import httpx
import pytest
from websockets.sync.client import connect

from studio.episodes import EpisodeLibrary
from studio.workflows.demo import record_scripted_episodes
from served import serve_studio
from waiting import wait_until

DEMO_STEPS = 260  # a training sequence's length (policy.data.SEQUENCE_STEPS)


@pytest.fixture(scope="module")
def jobs_server(tmp_path_factory):
    data = tmp_path_factory.mktemp("jobs")
    with EpisodeLibrary(data) as library:
        ids = [r.id for r in record_scripted_episodes(library, 3, bed_heights_cm=(59.0, 65.0, 71.0), seed=5,
                                                     steps=DEMO_STEPS)]
        library.label(ids[2], tags=("short",))
    server = serve_studio(data)
    server.ids, server.data = ids, data
    yield server
    server.stop()


@pytest.fixture()
def api(jobs_server):
    with httpx.Client(base_url=jobs_server.url, timeout=60.0) as client:
        yield client


def _wait_job(api, job_id: str, states: set[str], timeout_s: float = 240.0) -> dict:
    return wait_until(lambda: (r := api.get(f"/api/jobs/{job_id}").json())["state"] in states and r,
                      timeout_s=timeout_s, period_s=0.2, what=f"job {job_id} to reach {sorted(states)}")


def test_the_plan_counts_the_selection_holds_out_validation_and_estimates(api):
    plan = api.post("/api/jobs/train/plan", json={"recipe": "scratch", "epochs": 3}).json()
    assert plan["episodes"] == 3 and plan["refusal"] is None
    assert plan["validation"] == "held_out" and plan["validation_episodes"] == 1 and plan["train_episodes"] == 2
    assert any("held out" in note for note in plan["notes"])
    assert plan["epochs"] == 3 and plan["estimate_s"] > 0 and plan["estimate_basis"]
    two = api.post("/api/jobs/train/plan", json={"query": {"bed_height_max_cm": 66.0}, "recipe": "scratch"}).json()
    assert two["episodes"] == 2 and two["validation"] == "none"
    assert any("training loss" in note for note in two["notes"])
    assert api.post("/api/jobs/train/plan", json={"query": {"tag": "short"}}).json()["episodes"] == 1


@pytest.mark.parametrize("form, words", [
    ({"query": {"source": "nobody"}}, "no episodes selected"),
    ({"start_policy": "../../../etc/passwd"}, "not a policy"),
    ({"start_policy": "junk.pt"}, "not a policy checkpoint"),
    ({"recipe": "sometimes"}, "recipe"),
    ({"epochs": 0}, "epochs"),
])
def test_a_form_that_cannot_run_is_refused_in_one_line_and_starts_nothing(api, jobs_server, form, words):
    (jobs_server.data / "junk.pt").write_bytes(b"not a checkpoint")
    before = api.get("/api/jobs").json()["jobs"]
    response = api.post("/api/jobs/train", json=form)
    assert response.status_code == 422, response.text
    assert words in response.json()["error"] and "\n" not in response.json()["error"]
    assert api.get("/api/jobs").json()["jobs"] == before


def test_episodes_of_different_lengths_are_refused(api, jobs_server):
    with EpisodeLibrary(jobs_server.data) as library:
        odd = record_scripted_episodes(library, 1, bed_heights_cm=(62.0,), seed=9, steps=DEMO_STEPS // 2)[0].id
    jobs_server.service.library.refresh()
    try:
        response = api.post("/api/jobs/train", json={"recipe": "scratch"})
        assert response.status_code == 422 and "differ in length" in response.json()["error"]
        assert f"1 of {DEMO_STEPS // 2} steps" in response.json()["error"]
    finally:
        jobs_server.service.library.delete(odd)


def test_the_servers_sequence_length_is_the_trainings():
    from policy.data import SEQUENCE_STEPS
    from studio.server.jobs_desk import TRAIN_SEQUENCE_STEPS

    assert TRAIN_SEQUENCE_STEPS == SEQUENCE_STEPS


def test_a_real_training_job_runs_streams_events_and_its_checkpoint_joins_the_policies(api, jobs_server):
    ws_url = jobs_server.url.replace("http", "ws", 1) + "/ws/jobs"
    with connect(ws_url, open_timeout=30) as ws:
        hello = json.loads(ws.recv(timeout=30))
        assert hello["type"] == "jobs"
        started = api.post("/api/jobs/train", json={"recipe": "scratch", "epochs": 2, "seed": 1}).json()
        job = started["job"]
        assert job["state"] in ("queued", "running") and started["plan"]["validation"] == "held_out"
        seen: set[str] = set()
        while "state:done" not in seen and "state:failed" not in seen:
            event = json.loads(ws.recv(timeout=240))["event"]
            if event["job_id"] == job["id"]:
                seen.add(event["type"] if event["type"] != "state" else f"state:{event['payload']['state']}")
    done = api.get(f"/api/jobs/{job['id']}").json()
    assert done["state"] == "done", api.get(f"/api/jobs/{job['id']}/log").json()
    assert {"progress", "epoch", "state:running"} <= seen
    rows = api.get(f"/api/jobs/{job['id']}/curves").json()["rows"]
    assert [r["epoch"] for r in rows] == [1, 2] and all(r["train_image_loss"] > 0 for r in rows)
    assert rows[-1]["validation_source"] == "validation"  # a held-out episode: the page names the curve validation
    policies = {p["path"]: p for p in api.get("/api/policies").json()["policies"]}
    mine = next(p for p in policies.values() if p["job_id"] == job["id"])
    assert mine["epochs"] == 2 and mine["episodes"] == 3 and mine["model"] == "sknet" and mine["recipe"] == "scratch"
    assert mine["validation_source"] == "validation"
    assert any(p["origin"] == "shipped" and p["name"] == "sknet_dagger" for p in policies.values())
    renamed = api.post("/api/policies/rename", json={"path": mine["path"], "name": "first try"}).json()
    assert renamed["name"] == "first try"
    assert api.post("/api/policies/trash", json={"path": next(p for p in policies if "pretrained" in p)}
                    ).status_code == 409


def test_cancel_ends_a_running_training_and_resume_continues_it(api):
    job = api.post("/api/jobs/train", json={"recipe": "scratch", "epochs": 400, "seed": 2}).json()["job"]
    wait_until(lambda: api.get(f"/api/jobs/{job['id']}/curves").json()["rows"], timeout_s=240, period_s=0.5,
               what="the long training's first epoch")
    api.post(f"/api/jobs/{job['id']}/cancel")
    cancelled = _wait_job(api, job["id"], {"cancelled", "done", "failed"})
    assert cancelled["state"] == "cancelled"
    resumed = api.post(f"/api/jobs/{job['id']}/resume", json={"epochs": 2}).json()
    assert resumed["kind"] == "train" and "--resume" in resumed["args"] and resumed["run_dir"] == job["run_dir"]
    assert _wait_job(api, resumed["id"], {"done", "failed", "cancelled"})["state"] == "done"
    assert api.post("/api/jobs/no-such-job/cancel").status_code == 404


def test_an_evaluation_job_of_the_shipped_policy_gives_table_one(api, jobs_server):
    policy = next(p for p in api.get("/api/policies").json()["policies"] if p["name"] == "sknet_dagger")
    job = api.post("/api/jobs/eval", json={"policy": policy["path"], "trials": 1, "bed_heights_cm": [65.0]}).json()
    done = _wait_job(api, job["id"], {"done", "failed", "cancelled"}, timeout_s=300)
    assert done["state"] == "done", api.get(f"/api/jobs/{job['id']}/log").json()
    result = done["result"]
    text = json.dumps(result)
    assert "65" in text and ("reaching" in text or "lifting" in text)
    names = sorted(p.rsplit("/", 1)[-1] for p in result["plots"])
    assert names == ["hand_height.png", "sknet_ab.png", "wrist_torque.png"]
    for name in names:
        png = api.get(f"/api/jobs/{job['id']}/plots/{name}")
        assert png.status_code == 200 and png.content.startswith(b"\x89PNG")
    assert api.get(f"/api/jobs/{job['id']}/plots/..%2Fjob.log").status_code in (404, 422)
    listed = next(p for p in api.get("/api/policies").json()["policies"] if p["path"] == policy["path"])
    assert listed["last_evaluation_job"] == job["id"]
    bad = api.post("/api/jobs/eval", json={"policy": "/etc/passwd"})
    assert bad.status_code == 422 and "not a policy" in bad.json()["error"]
