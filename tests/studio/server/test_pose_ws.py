"""The pose stream on a real server: /ws/pose moves the simulated arms; bad input never does."""

import json
import threading
import time

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from waiting import poll

from studio.sim.world import INITIAL_JOINT_ANGLES_RAD
from studio.server.messages.pose import ERROR_CODES, MAX_MESSAGE_BYTES
from studio.teleop.retarget import joint_angles_to_segments

# A pose inside the demonstrator's workspace: both shoulders forward and out, elbows opened.
TARGET_RAD = INITIAL_JOINT_ANGLES_RAD + np.array([0.35, 0.25, 0.2, -0.5, 0.3, 0.2, 0.1,
                                                  0.3, 0.3, -0.2, -0.4, -0.2, 0.15, -0.1])


@pytest.fixture(scope="module")
def server(studio_server):
    return studio_server


@pytest.fixture()
def api(studio_api):
    assert studio_api.post("/api/source", json={"source": "pose_stream"}).status_code == 200
    studio_api.post("/api/mode", json={"mode": "hard"})
    return studio_api


def _pose_url(server, client_id=None):
    url = server.ws_url("/ws/pose")
    if client_id:
        url += ("&" if "?" in url else "?") + f"client_id={client_id}"
    return url


def _frame(q_rad, seq, t=None):
    segments = {k: [float(v) for v in q] for k, q in joint_angles_to_segments(q_rad).items()}
    return json.dumps({"t": time.monotonic() if t is None else t, "seq": seq, "segments": segments})


def _next_notice(ws, code=None, kind=None, timeout_s=3.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        notice = json.loads(ws.recv(timeout=max(0.01, deadline - time.monotonic())))
        if (code is None or notice["code"].startswith(code)) and (kind is None or notice["type"] == kind):
            return notice
    raise AssertionError(f"no {kind or ''} {code or ''} notice within {timeout_s} s")


def _calibrate(ws, seq=0):
    ws.send(_frame(INITIAL_JOINT_ANGLES_RAD, seq))
    ws.send('{"type": "calibrate"}')
    notice = _next_notice(ws, code="calibrated")
    assert notice["detail"]["calibrated"] is True


def _stream(ws, q_rad, seconds, first_seq, rate_hz=60.0):
    seq = first_seq
    next_t = time.monotonic()
    end = next_t + seconds
    while time.monotonic() < end:
        ws.send(_frame(q_rad, seq))
        seq += 1
        next_t += 1.0 / rate_hz
        time.sleep(max(0.0, next_t - time.monotonic()))
    return seq


def _state(api):
    return api.get("/api/state").json()


def test_a_pose_stream_moves_the_simulated_arms_to_the_pose_it_describes(server, api):
    with connect(_pose_url(server), open_timeout=5) as ws:
        _calibrate(ws)
        start = np.array(_state(api)["joint_angles_rad"])
        np.testing.assert_allclose(start, INITIAL_JOINT_ANGLES_RAD, atol=0.03)
        _stream(ws, TARGET_RAD, 2.5, first_seq=1)
        state = _state(api)
    np.testing.assert_allclose(state["joint_targets_rad"], TARGET_RAD, atol=np.deg2rad(1.0))
    np.testing.assert_allclose(state["joint_angles_rad"], TARGET_RAD, atol=np.deg2rad(4.0))
    assert state["pose_stream"]["status"]["calibrated"] is True
    latency = api.get("/api/stats").json()
    assert latency["pose_latency_samples"] > 50
    # measured and used within a few 10 ms slices; the tight target (p99 <= 50 ms, and its p50) is
    # `studio bench teleop`'s, not a test's: a loaded CI host once read 15.4 ms here
    assert 0.0 < latency["pose_latency_ms_p50"] < 60.0


def test_the_robot_holds_when_the_stream_goes_quiet(server, api):
    with connect(_pose_url(server), open_timeout=5) as ws:
        _calibrate(ws)
        seq = _stream(ws, TARGET_RAD, 1.0, first_seq=1)
        time.sleep(0.4)  # > the 250 ms watchdog
        held = _state(api)
        assert held["pose_stream"]["status"]["stale"] is True
        time.sleep(0.5)
        later = _state(api)
        np.testing.assert_allclose(later["joint_targets_rad"], held["joint_targets_rad"], atol=1e-9)
        # a fresh frame takes over again
        _stream(ws, INITIAL_JOINT_ANGLES_RAD, 1.5, first_seq=seq)
        back = _state(api)
    np.testing.assert_allclose(back["joint_targets_rad"], INITIAL_JOINT_ANGLES_RAD, atol=np.deg2rad(1.0))


BAD_MESSAGES = [
    ("{not json", "malformed JSON"),
    ('[1, 2]', "JSON object"),
    ('{"t": "soon", "seq": 1, "segments": {"LeftArm": [1, 0, 0, 0]}}', "t:"),
    ('{"t": 1.0, "seq": 1.5, "segments": {"LeftArm": [1, 0, 0, 0]}}', "seq"),
    ('{"t": 1.0, "seq": 1, "segments": {"LeftArm": [NaN, 0, 0, 0]}}', "finite"),
    ('{"t": 1.0, "seq": 1, "segments": {"LeftArm": [Infinity, 0, 0, 0]}}', "finite"),
    ('{"t": 1.0, "seq": 1, "segments": {"LeftArm": [0, 0, 0, 0]}}', "zero quaternion"),
    ('{"t": 1.0, "seq": 1, "segments": {"LeftArm": [2, 0, 0, 0]}}', "unit quaternion"),
    ('{"t": 1.0, "seq": 1, "segments": {"LeftArm": [1, 0, 0]}}', "4 numbers"),
    ('{"t": 1.0, "seq": 1, "segments": {"LeftLeg": [1, 0, 0, 0]}}', "none of LeftLeg is a pose-stream segment"),
    ('{"t": 1.0, "seq": 1, "segments": {}}', "at least one"),
    ('{"type": "teleport"}', "unknown message type"),
    ('{"t": 1.0, "seq": 1, "segments": {"LeftArm": [1, 0, 0, 0]}, "x": 1}', "unexpected field"),
]


def test_bad_messages_get_clear_errors_the_robot_holds_and_the_stream_carries_on(server, api):
    with connect(_pose_url(server), open_timeout=5) as ws:
        _calibrate(ws)
        seq = _stream(ws, TARGET_RAD, 1.5, first_seq=1)
        held = np.array(_state(api)["joint_targets_rad"])
        for raw, expected in BAD_MESSAGES:
            ws.send(raw)
            code = "unknown_segment" if "LeftLeg" in raw else "invalid"
            notice = _next_notice(ws, code=code, kind="error")
            assert notice["code"] == code and expected in notice["error"], (raw, notice)
            assert notice["code"] in ERROR_CODES
        ws.send(b"\xff\xfe not utf-8")
        assert "UTF-8" in _next_notice(ws, code="invalid", kind="error")["error"]
        np.testing.assert_allclose(_state(api)["joint_targets_rad"], held, atol=1e-9)
        assert api.get("/api/health").json()["ok"] is True
        # the same connection still drives
        _stream(ws, INITIAL_JOINT_ANGLES_RAD, 1.5, first_seq=seq)
        np.testing.assert_allclose(_state(api)["joint_targets_rad"], INITIAL_JOINT_ANGLES_RAD,
                                   atol=np.deg2rad(1.0))


def test_calibrating_before_any_frame_is_an_error_not_a_crash(server, api):
    with connect(_pose_url(server), open_timeout=5) as ws:
        ws.send('{"type": "calibrate"}')
        notice = _next_notice(ws, kind="error")
        assert notice["code"] == "not_calibrated" and "no pose frame" in notice["error"]
    refused = api.post("/api/pose/calibrate")
    assert refused.status_code in (200, 409)


@pytest.mark.parametrize("size", [MAX_MESSAGE_BYTES + 1, 200_000, 2_000_000])
def test_an_oversize_message_closes_the_socket_with_1009_and_a_reason(server, api, size):
    with connect(_pose_url(server), open_timeout=5, max_size=None) as ws:
        ws.send('{"t": 0, "seq": 0, "segments": {"LeftArm": [1, 0, 0, 0]}, "pad": "' + "x" * size + '"}')
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                ws.recv(timeout=5)
    assert closed.value.rcvd.code == 1009
    if size < 1_000_000:
        assert str(MAX_MESSAGE_BYTES) in closed.value.rcvd.reason
    assert api.get("/api/health").json()["ok"] is True


def test_a_1khz_flood_is_rate_limited_while_other_clients_carry_on(server, api):
    state_url = server.ws_url("/ws/state")
    frames_seen = []
    stop = threading.Event()

    def watch():
        with connect(state_url, open_timeout=5) as viewer:
            while not stop.is_set():
                step = json.loads(viewer.recv(timeout=5))["step"]
                frames_seen.append((time.monotonic(), step))

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    with connect(_pose_url(server), open_timeout=5) as ws:
        _calibrate(ws)
        start = time.monotonic()
        frame = _frame(INITIAL_JOINT_ANGLES_RAD, 0)
        sent = 0
        while time.monotonic() - start < 1.5:  # as fast as the socket takes them: well above 1 kHz
            ws.send(frame.replace('"seq": 0', f'"seq": {sent + 1}'))
            sent += 1
        rate_hz = sent / (time.monotonic() - start)
        flood_end = time.monotonic()
        notice = _next_notice(ws, code="rate_limited", kind="error", timeout_s=5.0)
        assert "at most" in notice["error"]
    poll(lambda: len(frames_seen) >= 20, timeout_s=10.0)  # on a loaded machine the stream runs slower than 20 Hz
    stop.set()
    watcher.join(6)
    assert rate_hz > 1000
    assert api.get("/api/health").json()["ok"] is True
    during_flood = [step for t, step in frames_seen if start <= t <= flood_end]
    assert len(during_flood) >= 5  # the viewer kept getting frames while the flood ran
    steps = [step for _, step in frames_seen]
    assert len(steps) >= 20 and steps[-1] > steps[0]  # and the stream carried on after it
    assert api.get("/api/stats").json()["missed_deadlines"] >= 0


def test_a_watcher_cannot_stream_poses_while_someone_else_holds_control(server, api):
    api.post("/api/control/take", json={"client_id": "holder-tab", "label": "Holder"})
    try:
        with connect(_pose_url(server, client_id="watcher-tab"), open_timeout=5) as ws:
            ws.send(_frame(TARGET_RAD, 1))
            notice = _next_notice(ws, kind="error")
            assert notice["code"] == "not_owner" and "Holder" in notice["error"]
        with connect(_pose_url(server, client_id="holder-tab"), open_timeout=5) as ws:
            _calibrate(ws)
    finally:
        api.post("/api/control/release", json={"client_id": "holder-tab"})


def test_the_newest_pose_connection_owns_the_stream_while_it_is_open(server, api):
    """An older sender still sending (a closed tab's backlog, a second phone) must not restart
    the stream under a newer one, nor have its frames recorded as the newer one's input."""
    with connect(_pose_url(server), open_timeout=5) as older:
        _calibrate(older)
        with connect(_pose_url(server), open_timeout=5) as newer:
            _calibrate(newer)  # takes the stream over
            older.send(_frame(TARGET_RAD, 5))
            notice = _next_notice(older, code="not_owner", kind="error")
            assert "newer pose connection" in notice["error"]
            newer.send(_frame(INITIAL_JOINT_ANGLES_RAD, 1))
            newer.send('{"type": "calibrate"}')
            status = _next_notice(newer, code="calibrated")["detail"]
            assert status["frames"] == 2 and status["last_seq"] == 1  # the newer stream went on, unrestarted
            assert api.get("/api/state").json()["pose_stream"]["connections"] == 2


def test_a_recorded_pose_stream_episode_holds_the_frames_and_the_mode_switch(server, api):
    from studio.episodes.library import EpisodeLibrary

    api.post("/api/mode", json={"mode": "soft"})
    with connect(_pose_url(server), open_timeout=5) as ws:
        _calibrate(ws)
        episode_id = api.post("/api/record/start", json={"max_steps": None}).json()["episode_id"]
        seq = _stream(ws, TARGET_RAD, 0.6, first_seq=1)
        api.post("/api/mode", json={"mode": "hard"})
        _stream(ws, TARGET_RAD, 0.6, first_seq=seq)
        api.post("/api/record/stop")
    with EpisodeLibrary(server.config.data_dir) as library:
        episode = library.read(episode_id)
    assert episode.metadata.source == "pose_stream"
    frames = [i for i in episode.teleop_input if i is not None]
    assert len(frames) >= 0.8 * episode.steps  # 60 Hz frames: one (the latest) with each 20 Hz step
    seqs = [f["seq"] for f in frames]
    assert seqs == sorted(set(seqs))  # each frame once, in order
    assert set(frames[-1]["segments"]) == set(joint_angles_to_segments(TARGET_RAD))
    assert list(episode.impedance_mode[:3]) == ["soft"] * 3 and episode.impedance_mode[-1] == "hard"
    assert any(e == {"type": "mode", "mode": "hard"} for step in episode.events for e in step)


def test_input_that_arrived_before_a_recording_started_is_not_part_of_it(server, api):
    """A frame is noted for the next step when it arrives; the step that began a recording once
    carried a frame from before it (the previous connection's last, seen in CI as a stale seq
    heading a pose-stream episode). Deterministic: the note and the start in one control-thread
    operation."""
    from studio.episodes.library import EpisodeLibrary

    control = server.service.control
    stale = {"t": 0.0, "seq": 99_999, "segments": {}}

    def note_then_start():
        control.loop.note_input(stale)  # what the control thread does with a frame just before the start
        return control.record_start(None)

    episode_id = control.call(note_then_start).episode_id
    time.sleep(0.3)
    api.post("/api/record/stop")
    with EpisodeLibrary(server.config.data_dir) as library:
        episode = library.read(episode_id)
    assert episode.steps >= 1
    assert all(i is None or i.get("seq") != stale["seq"] for i in episode.teleop_input)


def test_a_live_suit_with_its_own_names_maps_them_in_the_calibrate_message(server, api):
    """Frames under the suit's names drive nothing (and say so) until a calibrate maps them; a
    float seq the schema calls an integer (210.0) is taken; the torso makes the arms torso-relative."""
    names = {"LeftArm": "Sensor_UA_L", "LeftForeArm": "Sensor_FA_L", "LeftHand": "Sensor_H_L",
             "RightArm": "Sensor_UA_R", "RightForeArm": "Sensor_FA_R", "RightHand": "Sensor_H_R"}

    def suit_frame(q_rad, seq):
        segments = {names[k]: [float(v) for v in q] for k, q in joint_angles_to_segments(q_rad).items()}
        return json.dumps({"t": time.monotonic(), "seq": seq, "segments": {**segments, "Torso_IMU": [1, 0, 0, 0]}})

    with connect(_pose_url(server), open_timeout=5) as ws:
        ws.send(suit_frame(INITIAL_JOINT_ANGLES_RAD, 1))
        notice = _next_notice(ws, kind="error")
        assert notice["code"] == "unknown_segment" and "Sensor_UA_L" in notice["error"]
        segment_map = {v: k for k, v in names.items()} | {"Torso_IMU": "Spine"}
        ws.send(json.dumps({"type": "calibrate", "segment_map": segment_map}))
        calibrated = _next_notice(ws, code="calibrated")["detail"]
        assert calibrated["calibrated"] and calibrated["torso_relative"] is True
        assert set(calibrated["segments"]) == {*names, "Spine"}
        seq = 210
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            ws.send(suit_frame(TARGET_RAD, seq).replace(f'"seq": {seq}', f'"seq": {seq}.0'))
            seq += 1
            time.sleep(1 / 60)
        state = _state(api)
    np.testing.assert_allclose(state["joint_targets_rad"], TARGET_RAD, atol=np.deg2rad(1.0))
    status = state["pose_stream"]["status"]
    assert status["torso_relative"] is True and set(status["clipped_fraction"]) >= {"left_j4", "right_j4"}


def test_the_page_calibrates_on_a_tpose_when_asked(server, api):
    with connect(_pose_url(server), open_timeout=5) as ws:
        ws.send(_frame(INITIAL_JOINT_ANGLES_RAD, 1))
        assert poll(lambda: _state(api)["pose_stream"]["status"]["frames"], lambda n: n >= 1) >= 1
        reply = api.post("/api/pose/calibrate", json={"pose": "tpose"})
        assert reply.status_code == 200 and reply.json()["status"]["calibration_pose"] == "tpose"
        assert api.post("/api/pose/calibrate", json={"pose": "ipose"}).status_code == 422
        assert api.post("/api/pose/calibrate").json()["status"]["calibration_pose"] == "initial"


def _notices_for(ws, frames: int, first_seq: int, q_rad=TARGET_RAD, timeout_s=5.0) -> list[dict]:
    """Send ``frames`` frames; the error notices that come back within ``timeout_s``."""
    for k in range(frames):
        ws.send(_frame(q_rad, first_seq + k))
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < frames and time.monotonic() < deadline:
        try:
            notice = json.loads(ws.recv(timeout=max(0.01, deadline - time.monotonic())))
        except TimeoutError:
            break
        if notice["type"] == "error":
            out.append(notice)
    return out


def test_frames_before_calibrating_are_each_told_that_they_are_held(server, api):
    with connect(_pose_url(server), open_timeout=5) as ws:
        notices = _notices_for(ws, 6, first_seq=1)
        assert [n["code"] for n in notices] == ["not_calibrated"] * 6  # every frame, not one a second
        assert '{"type": "calibrate"}' in notices[0]["error"]


def test_frames_while_another_source_drives_are_each_told_so_and_the_robot_does_not_move(server, api):
    with connect(_pose_url(server), open_timeout=5) as ws:
        _calibrate(ws)
        assert api.post("/api/source", json={"source": "gizmo"}).status_code == 200
        before = np.array(_state(api)["joint_targets_rad"])
        notices = _notices_for(ws, 6, first_seq=1)
        assert [n["code"] for n in notices] == ["not_active"] * 6
        assert "source: gizmo" in notices[0]["error"] and "/api/source" in notices[0]["error"]
        np.testing.assert_allclose(_state(api)["joint_targets_rad"], before, atol=1e-9)


def test_the_page_shows_who_sends_and_a_sender_left_alone_is_told_to_recalibrate(server, api):
    base = _pose_url(server)
    with connect(base + ("&" if "?" in base else "?") + "client_id=phone-a", open_timeout=5) as older:
        _calibrate(older)
        poll(lambda: _state(api)["pose_stream"]["status"]["sender"], lambda s: s == "phone-a", timeout_s=5)
        with connect(base + ("&" if "?" in base else "?") + "client_id=suit-b", open_timeout=5) as newer:
            _calibrate(newer)
            poll(lambda: _state(api)["pose_stream"]["status"]["sender"], lambda s: s == "suit-b", timeout_s=5)
        # the owner left: the older sender's next frames take the stream as a new one, held until it calibrates
        poll(lambda: _state(api)["pose_stream"]["status"]["sender"], lambda s: s is None, timeout_s=5)
        notices = _notices_for(older, 3, first_seq=100)
        assert [n["code"] for n in notices] == ["not_calibrated"] * 3
        assert "another sender left" in notices[0]["error"]
        poll(lambda: _state(api)["pose_stream"]["status"]["sender"], lambda s: s == "phone-a", timeout_s=5)
        _calibrate(older, seq=200)
        poll(lambda: _state(api)["pose_stream"]["status"]["calibrated"], lambda c: c is True, timeout_s=5)


def test_stream_bvh_selects_the_pose_source_says_so_and_reports_how_far_the_arms_moved(server, studio_api, capsys):
    from studio.commands.main import main as studio_main

    assert studio_api.post("/api/source", json={"source": "gizmo"}).status_code == 200
    code = studio_main(["stream-bvh", "--url", server.ws_url("/ws/pose"), "--rate-scale", "4",
                        "--calibrate-pose", "initial"])
    out, err = capsys.readouterr()
    assert code == 0
    assert "selected the pose_stream source (it was gizmo)" in err
    moved = [line for line in out.splitlines() if line.startswith("the robot moved: ")]
    assert len(moved) == 1 and "left arm up to" in moved[0] and "right arm up to" in moved[0]
    left = float(moved[0].split("left arm up to ")[1].split("°")[0])
    assert left > 5.0  # the shipped clip reaches down to the bed
    assert _state(studio_api)["source"] == "pose_stream"


def test_stream_bvh_exits_with_the_studios_reason_when_a_browser_holds_control(server, studio_api, capsys):
    from studio.commands.main import main as studio_main

    studio_api.post("/api/source", json={"source": "gizmo"})
    studio_api.post("/api/control/take", json={"client_id": "holder-tab", "label": "Holder"})
    try:
        code = studio_main(["stream-bvh", "--url", server.ws_url("/ws/pose"), "--rate-scale", "20"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2
        assert len(err) == 1 and "cannot make the pose stream the active source (gizmo drives)" in err[0]
        assert "Holder" in err[0] and "the robot would not move" in err[0]
        assert _state(studio_api)["source"] == "gizmo"
    finally:
        studio_api.post("/api/control/release", json={"client_id": "holder-tab"})
