"""`studio serve` through its HTTP API and /ws/state: a real server on loopback, free ports."""

import base64
import io
import json
import time

import httpx
import numpy as np
import pytest
from PIL import Image
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from waiting import poll, wait_until

from studio.episodes.library import EpisodeLibrary
from studio.server.runner import StudioServer
from studio.server.service import StudioConfig
from studio.sim.world import INITIAL_JOINT_ANGLES_RAD


@pytest.fixture(scope="module")
def server(studio_server):
    return studio_server


@pytest.fixture()
def api(studio_api):
    return studio_api


def test_health_says_ok(api):
    response = api.get("/api/health")
    assert response.status_code == 200
    body = response.json()
    assert body["ok"] is True and body["control_running"] is True


def test_state_reports_fourteen_joints_mode_and_recording(api):
    state = api.get("/api/state").json()
    assert len(state["joint_angles_rad"]) == 14
    assert all(np.isfinite(state["joint_angles_rad"]))
    assert state["impedance_mode"] in ("soft", "hard")
    assert state["recording"] is False
    assert state["source"] == "gizmo"


def test_the_world_advances_at_twenty_hertz(api):
    first = api.get("/api/state").json()
    time.sleep(1.0)
    second = api.get("/api/state").json()
    steps = second["step"] - first["step"]
    assert 16 <= steps <= 24
    assert second["time_s"] - first["time_s"] == pytest.approx(steps * 0.05, abs=1e-6)
    period = api.get("/api/stats").json()["control_period_ms_p50"]
    assert period == pytest.approx(50.0, abs=5.0)


def test_mode_toggles_and_the_controller_follows(api):
    assert api.post("/api/mode", json={"mode": "toggle"}).json() == {"operator_mode": "hard"}
    wait_until(lambda: api.get("/api/state").json()["impedance_mode"] == "hard")
    assert api.post("/api/mode", json={"mode": "soft"}).json() == {"operator_mode": "soft"}
    wait_until(lambda: api.get("/api/state").json()["impedance_mode"] == "soft")


@pytest.mark.parametrize("path, body, expected", [
    ("/api/mode", b'{"mode": ', "malformed JSON"),
    ("/api/mode", b'{"mode": "firm"}', "mode"),
    ("/api/mode", b'{"mode": 1}', "mode"),
    ("/api/mode", b'{"mode": "hard", "extra": 1}', "extra"),
    ("/api/mode", b'[1, 2, 3]', "valid dictionary"),
    ("/api/bed_height", b'{"bed_height_cm": "65"}', "valid number"),
    ("/api/bed_height", b'{"bed_height_cm": NaN}', "finite"),
    ("/api/bed_height", b'{"bed_height_cm": Infinity}', "finite"),
    ("/api/bed_height", b'{"bed_height_cm": 90}', "less than or equal to 73"),
    ("/api/bed_height", b'{"bed_height_cm": 40}', "greater than or equal to 54"),
    ("/api/source", b'{"source": "telepathy"}', "source"),
    ("/api/record/start", b'{"max_steps": -3}', "max_steps"),
    ("/api/record/start", b'{"max_steps": 1.5}', "max_steps"),
    ("/api/control/take", b'{"client_id": "../../etc"}', "client_id"),
])
def test_bad_requests_get_a_clear_error_and_the_robot_holds(api, path, body, expected):
    before = api.get("/api/state").json()
    response = api.post(path, content=body, headers={"Content-Type": "application/json"})
    assert response.status_code == 422
    error = response.json()
    assert expected in error["error"] and error["code"] == "invalid_request"
    after = api.get("/api/state").json()
    np.testing.assert_allclose(after["joint_targets_rad"], before["joint_targets_rad"], atol=1e-9)
    assert after["bed_height_cm"] == before["bed_height_cm"]
    assert after["recording"] is False
    assert api.get("/api/health").json()["ok"] is True


def test_an_oversize_body_is_refused_with_413(api):
    response = api.post("/api/mode", content=b'{"mode": "' + b"x" * 100_000 + b'"}',
                        headers={"Content-Type": "application/json"})
    assert response.status_code == 413
    assert "64" in response.json()["error"] or "bytes" in response.json()["error"]
    assert api.get("/api/health").json()["ok"] is True


def test_a_bad_client_header_is_refused(api):
    response = api.post("/api/mode", json={"mode": "hard"}, headers={"X-Studio-Client": "no spaces allowed"})
    assert response.status_code == 400
    assert "client id" in response.json()["error"]


def test_a_flood_of_api_calls_is_rate_limited_and_the_server_carries_on(server, api):
    # the flood comes from a loopback address of its own (the limit is per client address), so the
    # bucket it drains is not the one the module's later tests use
    flood_transport = httpx.HTTPTransport(local_address="127.0.0.2")
    with httpx.Client(base_url=server.url, headers=api.headers, timeout=15.0, transport=flood_transport) as flood:
        codes = [flood.post("/api/mode", json={"mode": "soft"}).status_code for _ in range(300)]
        poll(lambda: flood.post("/api/mode", json={"mode": "soft"}).status_code, lambda c: c == 200, timeout_s=10)
    # a loaded machine may serve fewer than the limit's 50 calls a second, so whether this flood
    # reaches 429 depends on the host; the limit itself is checked at a rate no host misses below
    assert 200 in codes and set(codes) <= {200, 429}
    assert api.get("/api/health").json()["ok"] is True
    # the other clients' budget is untouched: a burst from the module's own client passes whole
    assert [api.post("/api/mode", json={"mode": "soft"}).status_code for _ in range(10)] == [200] * 10


def test_the_guard_refuses_api_calls_past_the_rate_with_429_and_lets_reads_through():
    from starlette.applications import Starlette
    from starlette.responses import JSONResponse
    from starlette.routing import Route
    from starlette.testclient import TestClient

    from studio.server.auth import GuardMiddleware

    async def ok(_request):
        return JSONResponse({"ok": True})

    inner = Starlette(routes=[Route("/api/mode", ok, methods=["GET", "POST"])])
    # 1 call a second after a burst of 5: 30 calls in a row pass at most 5 + their duration in seconds
    app = GuardMiddleware(inner, token=None, api_rate_per_s=1.0, api_burst=5.0)
    with TestClient(app) as client:
        responses = [client.post("/api/mode") for _ in range(30)]
        codes = [r.status_code for r in responses]
        assert codes[:5] == [200] * 5 and 429 in codes
        assert "too many" in responses[codes.index(429)].json()["error"]
        assert client.get("/api/mode").status_code == 200  # reads are not rate-limited


def test_bed_height_moves_the_bed_and_resets_the_scene(api):
    assert api.post("/api/bed_height", json={"bed_height_cm": 59}).json() == {"bed_height_cm": 59.0}
    state = api.get("/api/state").json()
    assert state["bed_height_cm"] == 59.0
    assert state["step"] < 10  # a fresh scene
    np.testing.assert_allclose(state["joint_targets_rad"], INITIAL_JOINT_ANGLES_RAD, atol=1e-6)
    api.post("/api/reset", json={"bed_height_cm": 65})
    assert api.get("/api/state").json()["bed_height_cm"] == 65.0


def test_control_lock_first_drives_others_watch_take_over_is_explicit(api):
    alice, bob = "alice-tab-1", "bob-tab-22"
    assert api.post("/api/control/take", json={"client_id": alice, "label": "Alice"}).json()["holder"] == alice
    # Bob watches: his commands and a plain take are refused
    refused = api.post("/api/mode", json={"mode": "hard"}, headers={"X-Studio-Client": bob})
    assert refused.status_code == 409 and "Alice" in refused.json()["error"]
    assert api.post("/api/mode", json={"mode": "hard"}).status_code == 409  # a script without an id, too
    assert api.post("/api/control/take", json={"client_id": bob}).status_code == 409
    # Alice drives
    assert api.post("/api/mode", json={"mode": "hard"}, headers={"X-Studio-Client": alice}).status_code == 200
    # Bob takes over explicitly; now Alice watches and cannot release what she no longer holds
    assert api.post("/api/control/take", json={"client_id": bob, "force": True}).json()["holder"] == bob
    assert api.post("/api/mode", json={"mode": "soft"}, headers={"X-Studio-Client": alice}).status_code == 409
    assert api.post("/api/control/release", json={"client_id": alice}).status_code == 409
    assert api.post("/api/control/release", json={"client_id": bob}).json()["holder"] is None
    assert api.post("/api/mode", json={"mode": "soft"}).status_code == 200


def test_record_start_stop_writes_an_indexed_episode(server, api):
    started = api.post("/api/record/start", json={"max_steps": None, "operator": "tester"}).json()
    assert started["recording"] is True
    episode_id = started["episode_id"]
    again = api.post("/api/record/start", json={})
    assert again.status_code == 409 and "already recording" in again.json()["error"]
    wait_until(lambda: api.get("/api/state").json()["recording_state"]["steps"] >= 8)
    stopped = api.post("/api/record/stop").json()
    assert stopped["recording"] is False and stopped["last_episode_id"] == episode_id
    assert stopped["last_end_reason"] == "stopped"
    assert api.post("/api/record/stop").status_code == 409
    with EpisodeLibrary(server.config.data_dir) as library:
        episode = library.get(episode_id)
    assert episode.steps == stopped["steps"] >= 8
    assert episode.source == "gizmo" and episode.operator == "tester"
    assert episode.bed_height_cm == 65.0


def test_recording_stops_by_itself_after_max_steps(server, api):
    episode_id = api.post("/api/record/start", json={"max_steps": 6}).json()["episode_id"]
    state = wait_until(lambda: (s := api.get("/api/state").json())["recording"] is False and s)
    assert state["recording_state"]["last_episode_id"] == episode_id
    assert state["recording_state"]["last_end_reason"] == "finished"

    def indexed():
        with EpisodeLibrary(server.config.data_dir) as library:
            return [e for e in library.list() if e.id == episode_id]

    assert wait_until(indexed)[0].steps == 6


def test_a_recording_ended_by_the_bed_height_is_saved_and_says_why(server, api):
    episode_id = api.post("/api/record/start", json={"max_steps": None}).json()["episode_id"]
    wait_until(lambda: api.get("/api/state").json()["recording_state"]["steps"] >= 3)
    assert api.post("/api/bed_height", json={"bed_height_cm": 65}).status_code == 200
    rec = api.get("/api/state").json()["recording_state"]
    # the page announces an end it did not ask for from this reason (studio_web/app.js)
    assert rec["recording"] is False and rec["last_episode_id"] == episode_id and rec["last_end_reason"] == "reset"
    with EpisodeLibrary(server.config.data_dir) as library:
        assert wait_until(lambda: [e for e in library.list() if e.id == episode_id] or library.refresh())[0].steps >= 3


def test_the_scripted_demonstrator_drives_and_keeps_its_own_mode(api):
    assert api.post("/api/source", json={"source": "scripted", "seed": 3}).json() == {"source": "scripted"}
    start = np.array(api.get("/api/state").json()["joint_angles_rad"])
    time.sleep(1.5)
    state = api.get("/api/state").json()
    assert state["source"] == "scripted"
    assert np.max(np.abs(np.array(state["joint_angles_rad"]) - start)) > 0.05
    refused = api.post("/api/mode", json={"mode": "hard"})
    assert refused.status_code == 409 and "scripted" in refused.json()["error"]


def test_pose_schema_documents_the_protocol(api):
    schema = api.get("/api/schema/pose").json()
    text = json.dumps(schema)
    assert "LeftForeArm" in text and "calibrate" in text and "seq" in text


def test_state_websocket_streams_state_and_both_eye_images(server):
    with connect(server.ws_url("/ws/state"), open_timeout=10) as ws:
        frames = [json.loads(ws.recv(timeout=5)) for _ in range(6)]
        assert all(f["type"] == "state" and len(f["joint_angles_rad"]) == 14 for f in frames)
        steps = [f["step"] for f in frames]
        assert steps == sorted(steps) and steps[-1] > steps[0]
        with_images = [f for f in frames if f.get("images")]
        assert with_images
        for side in ("left", "right"):
            data = with_images[-1]["images"][side].split(",", 1)[1]
            image = np.asarray(Image.open(io.BytesIO(base64.b64decode(data))))
            assert image.shape == (64, 64, 3) and image.std() > 5  # a rendered scene, not a blank
        ws.send("not json")
        while (reply := json.loads(ws.recv(timeout=5)))["type"] == "state":
            pass
        assert reply["type"] == "error" and reply["code"] == "invalid_message"
        ws.send('{"type": "ping"}')
        while (reply := json.loads(ws.recv(timeout=5)))["type"] == "state":
            pass
        assert reply["type"] == "pong"


def test_the_page_and_its_assets_are_served(api):
    page = api.get("/")
    assert page.status_code == 200 and "viser-frame" in page.text
    assert api.get("/static/app.js").status_code == 200
    assert api.get("/phone").status_code == 200
    config = api.get("/api/config").json()
    assert config["viser_port"] > 0 and config["viser_via_proxy"] is False
    assert {k["key"]: k["action"] for k in config["keys"]}["H"] == "toggle_mode"


# ----------------------------------------------------------------- token mode
@pytest.fixture(scope="module")
def token_server(tmp_path_factory):
    srv = StudioServer(StudioConfig(host="127.0.0.1", port=0, viser_port=0, token="s3cret-token-of-24-chars",
                                    data_dir=tmp_path_factory.mktemp("episodes_token"))).start()
    yield srv
    srv.stop()


@pytest.mark.parametrize("path", ["/api/health", "/api/state", "/", "/static/app.js", "/api/schema/pose",
                                  "/viser/"])
def test_with_a_token_every_http_request_without_it_is_refused(token_server, path):
    assert httpx.get(token_server.url + path).status_code == 401
    assert httpx.get(token_server.url + path, headers={"Authorization": "Bearer wrong"}).status_code == 401
    assert httpx.get(token_server.url + path, headers={"Authorization": "Bearer s3cret-token-of-24-chars"}).status_code == 200


def test_with_a_token_post_requests_need_it_too(token_server):
    url = token_server.url + "/api/mode"
    assert httpx.post(url, json={"mode": "hard"}).status_code == 401
    assert httpx.post(url, json={"mode": "soft"}, headers={"Authorization": "Bearer s3cret-token-of-24-chars"}).status_code == 200


def test_opening_the_page_with_the_token_sets_a_cookie_for_its_own_requests(token_server):
    with httpx.Client(base_url=token_server.url) as browser:
        assert browser.get("/?token=s3cret-token-of-24-chars").status_code == 200
        assert browser.get("/api/state").status_code == 200  # the cookie carries the token


@pytest.mark.parametrize("path", ["/ws/state", "/ws/pose", "/viser/ws/abcd1234"])
def test_with_a_token_websockets_without_it_are_refused(token_server, path):
    base = token_server.url.replace("http", "ws") + path
    with pytest.raises(InvalidStatus):
        with connect(base, open_timeout=5):
            pass
    with pytest.raises(InvalidStatus):
        with connect(base + "?token=nope", open_timeout=5):
            pass


def test_with_a_token_the_state_socket_and_the_3d_view_proxy_work(token_server):
    base = token_server.url.replace("http", "ws")
    with connect(base + "/ws/state?token=s3cret-token-of-24-chars", open_timeout=5) as ws:
        assert json.loads(ws.recv(timeout=5))["type"] == "state"
    import viser

    with connect(base + "/viser/ws/abcd1234?token=s3cret-token-of-24-chars", open_timeout=5,
                 subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
        assert isinstance(ws.recv(timeout=5), bytes)  # the scene, relayed from the loopback viser


def test_recording_a_demonstration_restarts_it_and_records_its_seed(server, api):
    api.post("/api/source", json={"source": "scripted", "seed": 41})
    time.sleep(0.5)
    started = api.post("/api/record/start", json={"max_steps": 8}).json()
    state = api.get("/api/state").json()
    assert state["step"] <= 3  # the scene was reset: the episode starts at the demonstration's start
    wait_until(lambda: api.get("/api/state").json()["recording"] is False)

    def indexed():
        with EpisodeLibrary(server.config.data_dir) as library:
            return [e for e in library.list() if e.id == started["episode_id"]]

    episode = wait_until(indexed)[0]
    assert episode.source == "scripted" and episode.seed == 41 and episode.steps == 8
    second = api.post("/api/record/start", json={"max_steps": 4}).json()
    wait_until(lambda: api.get("/api/state").json()["recording"] is False)
    with EpisodeLibrary(server.config.data_dir) as library:
        assert library.get(second["episode_id"]).seed == 42  # the next recording, the next demonstration
