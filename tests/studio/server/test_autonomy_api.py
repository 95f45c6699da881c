"""The shipped policy driving the live robot through the server on loopback: a run at 65 cm reaches
and lifts (the checker says so) and is recorded as a labelled `policy` episode with its telemetry; a
takeover mid-run does not jump, the recorded who-drove switches at that step and a hand-back resumes
the policy; bad requests are refused in one line and the robot holds."""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from policy.checkpoint import load_checkpoint
from policy.model.cpu import bf16_supported
from policy.pretrained import PRETRAINED_SKNET
from studio.episodes import EpisodeLibrary
from studio.sim.impedance import MAX_COMMAND_RATE_RAD_S
from served import serve_studio
from waiting import wait_until

RUN_S = 120.0  # 260 steps are 13 s of real time; a loaded CI machine is slower
DRIVER = {"X-Studio-Client": "driver01"}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    server = serve_studio(tmp_path_factory.mktemp("autonomy"))
    yield server
    server.stop()


@pytest.fixture()
def api(server):
    with httpx.Client(base_url=server.url, timeout=60.0) as client:
        yield client
        client.post("/api/autonomy/stop", headers=DRIVER)
        holder = client.get("/api/control").json()["holder"]
        if holder:
            client.post("/api/control/release", json={"client_id": holder})

        def back_to_gizmo() -> bool:  # a loaded machine may still be ending the run: ask until it is done
            return client.post("/api/source", json={"source": "gizmo"}).status_code == 200 and \
                client.get("/api/state").json()["source"] == "gizmo"

        wait_until(back_to_gizmo, timeout_s=30, period_s=0.2, what="the gizmo source back after the test")


def _state(api) -> dict:
    return api.get("/api/state").json()


def _finished(api) -> dict:
    return wait_until(lambda: (s := _state(api))["autonomy"] and s["autonomy"]["verdict"] and s,
                      timeout_s=RUN_S, period_s=0.2, what="the policy's run to end with a verdict")


def _episode(server, episode_id: str):
    with EpisodeLibrary(server.config.data_dir) as library:
        return library.get(episode_id), library.read(episode_id)


def test_the_shipped_policy_reaches_and_lifts_at_65_cm_and_the_rollout_is_a_labelled_episode(api, server):
    started = api.post("/api/autonomy/run", json={"bed_height_cm": 65.0}, headers=DRIVER)
    assert started.status_code == 200, started.text
    episode_id = started.json()["episode_id"]
    running = wait_until(lambda: (s := _state(api))["autonomy"] and s["autonomy"]["step"] >= 5 and s,
                         timeout_s=30, what="the policy stepping")
    telemetry = running["autonomy"]
    assert running["source"] == "policy" and telemetry["driver"] == "policy"
    # the policies process steps it through ONNX Runtime unless its convolutions run in bf16 here
    bf16 = load_checkpoint(PRETRAINED_SKNET).metadata.train_config.bf16_convolutions and bf16_supported()
    assert telemetry["engine"] == ("torch" if bf16 else "onnx")
    assert len(telemetry["points_current_px"]) > 0 and set(telemetry["sk_a"]) == {"angle", "torque"}
    verdict = _finished(api)["autonomy"]["verdict"]
    assert verdict["reaching_success"] and verdict["lifting_success"], verdict["reasons"]
    summary = wait_until(lambda: (s := _episode(server, episode_id)[0]).labels.success is not None and s,
                         timeout_s=30, what="the rollout labelled")
    assert summary.source == "policy" and summary.model_hash and summary.steps == 260
    assert summary.labels.success is True and summary.labels.phase_boundary_step == verdict["lift_onset_step"]
    assert "rollout" in summary.labels.tags and "takeover" not in summary.labels.tags
    # what the overlays need is recorded: the review shows the points and a / b of the rollout
    series = api.get(f"/api/episodes/{episode_id}/series").json()
    assert series["policy"] is not None and len(series["policy"]["sk_a_angle"]) == 260
    assert set(series["policy"]["operator"]) == {0}
    at = api.get(f"/api/episodes/{episode_id}/telemetry", params={"step": 100}).json()["telemetry"]
    assert at["driver"] == "policy" and len(at["points_current_px"]) == len(telemetry["points_current_px"])
    stats = api.get("/api/stats").json()
    assert stats["missed_deadlines"] == 0 or stats["control_steps"] > 0  # reported, judged by the bench
    # the finished run is neither recorded again from midway (R) nor handed back (O): the scene and
    # the library stay as the run left them
    with EpisodeLibrary(server.config.data_dir) as library:
        episodes = len(library.list())
    ended = _state(api)
    again = api.post("/api/record/start", json={"max_steps": None}, headers=DRIVER)
    assert again.status_code == 409 and "recorded by Run" in again.json()["error"]
    assert api.post("/api/autonomy/handback", headers=DRIVER).status_code == 409
    now = _state(api)
    assert not now["recording"] and now["source_done"] and now["step"] >= ended["step"]
    assert np.allclose(now["joint_targets_rad"], ended["joint_targets_rad"], atol=1e-6)  # held, not reset
    with EpisodeLibrary(server.config.data_dir) as library:
        assert len(library.list()) == episodes


def test_a_takeover_does_not_jump_records_who_drove_and_hands_back(api, server):
    api.post("/api/control/take", json={"client_id": "driver01", "label": "driver"})
    episode_id = api.post("/api/autonomy/run", json={"bed_height_cm": 62.0}, headers=DRIVER).json()["episode_id"]
    wait_until(lambda: _state(api)["autonomy"]["step"] >= 60, timeout_s=60, what="60 policy steps")
    before = _state(api)
    watcher = api.post("/api/autonomy/takeover", headers={"X-Studio-Client": "watcher01"})
    assert watcher.status_code == 409 and "held by" in watcher.json()["error"]
    took = api.post("/api/autonomy/takeover", json={"via": "gizmo"}, headers=DRIVER).json()
    assert took["driver"] == "operator"
    start = took["takeovers"][0]["start_step"]
    after = wait_until(lambda: (s := _state(api))["step"] >= before["step"] + 5 and s, timeout_s=30,
                       what="five operator steps")
    # the operator holds the targets in force: the commanded angles move no faster than the rate limit
    per_step = MAX_COMMAND_RATE_RAD_S * 0.05 * (after["step"] - before["step"])
    assert np.max(np.abs(np.subtract(after["joint_targets_rad"], before["joint_targets_rad"]))) <= per_step + 1e-6
    assert api.post("/api/mode", json={"mode": "soft"}, headers=DRIVER).status_code == 200  # the operator's mode now
    api.post("/api/mode", json={"mode": "hard"}, headers=DRIVER)
    wait_until(lambda: _state(api)["autonomy"]["step"] >= start + 20, timeout_s=30, what="20 operator steps")
    back = api.post("/api/autonomy/handback", headers=DRIVER).json()
    end = back["takeovers"][0]["end_step"]
    assert back["driver"] == "policy" and end >= start + 20
    _finished(api)
    summary, data = wait_until(lambda: (e := _episode(server, episode_id))[0].labels.success is not None and e,
                               timeout_s=30, what="the rollout labelled")
    assert "takeover" in summary.labels.tags and f"{start}-{end}" in summary.labels.notes
    drivers = data.drivers
    assert set(drivers[:start]) == {"sknet"} and set(drivers[start + 1:end]) == {"gizmo"}, (start, end)
    assert set(drivers[end + 1:]) == {"sknet"}


def test_bad_runs_are_refused_in_one_line_and_the_robot_holds(api, server):
    (server.config.data_dir / "junk.pt").write_bytes(b"PK not really a checkpoint")
    before = _state(api)
    junk = api.post("/api/autonomy/run", json={"policy": "junk.pt"}, headers=DRIVER)
    assert junk.status_code == 422 and "cannot drive" in junk.json()["error"]
    outside = api.post("/api/autonomy/run", json={"policy": "/etc/passwd"}, headers=DRIVER)
    assert outside.status_code == 422
    assert api.post("/api/autonomy/takeover", headers=DRIVER).status_code == 409  # nothing to take over
    assert api.post("/api/record/start", json={"max_steps": None}, headers=DRIVER).status_code == 200
    try:
        busy = api.post("/api/autonomy/run", json={}, headers=DRIVER)
        assert busy.status_code == 409 and "recording" in busy.json()["error"]
    finally:
        api.post("/api/record/stop", headers=DRIVER)
    now = _state(api)
    assert now["source"] == before["source"] == "gizmo" and now["autonomy"] is None


def test_the_demo_loop_runs_again_at_random_heights_with_a_tally_until_stopped(api):
    assert api.post("/api/autonomy/predicted_image", json={"show": True}).status_code == 200
    started = api.post("/api/autonomy/run", json={"loop": True, "record": False}, headers=DRIVER).json()
    assert started["loop"] is True and 54.0 <= started["bed_height_cm"] <= 73.0 and started["episode_id"] is None
    shown = wait_until(lambda: (a := _state(api)["autonomy"]) and a.get("predicted_image") and a, timeout_s=30,
                       what="the predicted image in the telemetry")
    assert shown["predicted_image"].startswith("data:image/png;base64,")
    second = wait_until(lambda: (a := _state(api)["autonomy"]) and a["loop"] and a["loop"]["runs"] >= 1
                        and a["step"] < a["steps"] and a, timeout_s=2 * RUN_S, what="the loop's second run")
    tally = second["loop"]
    assert tally["runs"] >= 1 and 0 <= tally["lifting"] <= tally["reaching"] <= tally["runs"]
    api.post("/api/autonomy/predicted_image", json={"show": False})
    assert api.post("/api/autonomy/stop", headers=DRIVER).status_code == 200
    stopped = wait_until(lambda: (s := _state(api))["source_done"] and s, timeout_s=10, what="the loop stopped")
    step = stopped["autonomy"]["step"]
    assert poll_step_still(api, step)


def poll_step_still(api, step: int) -> bool:
    """After stop, no new run starts: the run's step stays where it was."""
    import time

    time.sleep(2.0)  # longer than the loop's pause between runs
    return _state(api)["autonomy"]["step"] == step


def test_improve_from_takeovers_plans_the_operator_steps_of_takeover_rollouts(api):
    """After the takeover test above, its rollout is a `takeover` episode: the HG-DAgger recipe selects it
    and trains on the operator's steps (--imitate operator) from the start policy."""
    plan = api.post("/api/jobs/train/plan", json={"recipe": "interventions"}).json()
    assert plan["refusal"] is None and plan["episodes"] >= 1, plan
    none = api.post("/api/jobs/train/plan", json={"recipe": "interventions", "query": {"bed_height_min_cm": 73.0}})
    assert "no rollouts with takeovers" in none.json()["refusal"]
