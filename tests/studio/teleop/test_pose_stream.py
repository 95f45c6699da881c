"""Pose-stream messages (validation, JSON Schema) and the PoseStreamSource (calibration, watchdog, partial frames)."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

import studio  # noqa: F401
import mujoco

from studio.sim.types import ImpedanceMode
from studio.sim.world import INITIAL_JOINT_ANGLES_RAD, model_path
from studio.server.messages.pose import (
    MAX_MESSAGE_BYTES,
    CalibrateMessage,
    PoseMessage,
    parse_client_message,
    pose_protocol_json_schema,
)
from studio.server.routes.pose_ws import receive_pose_message
from studio.teleop.exceptions import PoseMessageError
from studio.teleop.pose_stream import SEGMENTS, PoseFrame, PoseStreamSource
from studio.teleop.retarget import axis_rotation, joint_angles_to_segments, matrix_to_quat

UNIT = [1.0, 0.0, 0.0, 0.0]


def frame(seq: int = 1, t: float = 0.0, **segments) -> str:
    return json.dumps({"t": t, "seq": seq, "segments": segments or {"LeftHand": UNIT}})


# ------------------------------------------------------------------ messages
def test_a_valid_frame_is_parsed_and_normalised():
    msg = parse_client_message(frame(7, 1.5, LeftArm=[1.004, 0, 0, 0], RightHand=[0.5, 0.5, 0.5, 0.5]))
    assert isinstance(msg, PoseMessage)
    assert (msg.t, msg.seq) == (1.5, 7)
    assert msg.segments["LeftArm"] == (1.0, 0.0, 0.0, 0.0)
    assert set(msg.segments) == {"LeftArm", "RightHand"}


def test_bytes_and_an_explicit_pose_type_are_accepted():
    raw = json.dumps({"type": "pose", "t": 0, "seq": 0, "segments": {"RightArm": UNIT}}).encode()
    assert parse_client_message(raw).segments == {"RightArm": (1.0, 0.0, 0.0, 0.0)}


def test_calibrate_message():
    assert isinstance(parse_client_message('{"type": "calibrate"}'), CalibrateMessage)


BAD_MESSAGES = {
    "malformed JSON": ('{"t": 0, "seq": 1, "segments": {', "malformed JSON"),
    "not an object": ("[1, 2, 3]", "expected a JSON object"),
    "not UTF-8": (b"\xff\xfe{}", "UTF-8"),
    "nested too deeply": ("[" * 5000 + "]" * 5000, "nested too deeply"),
    "unknown type": ('{"type": "teleport"}', "unknown message type"),
    "calibrate with extras": ('{"type": "calibrate", "seq": 3}', "unexpected field 'seq'"),
    "missing seq": ('{"t": 0, "segments": {"LeftHand": [1, 0, 0, 0]}}', "missing field 'seq'"),
    "extra field": ('{"t": 0, "seq": 1, "segments": {"LeftHand": [1, 0, 0, 0]}, "pose": 1}', "unexpected field"),
    "t a string": ('{"t": "now", "seq": 1, "segments": {"LeftHand": [1, 0, 0, 0]}}', "t: expected a number"),
    "t infinite": ('{"t": Infinity, "seq": 1, "segments": {"LeftHand": [1, 0, 0, 0]}}', "t: expected a finite"),
    "t overflowing": ('{"t": 1e999, "seq": 1, "segments": {"LeftHand": [1, 0, 0, 0]}}', "t: expected a finite"),
    "seq a float": ('{"t": 0, "seq": 1.5, "segments": {"LeftHand": [1, 0, 0, 0]}}', "seq: expected an integer"),
    "seq a string": ('{"t": 0, "seq": "1", "segments": {"LeftHand": [1, 0, 0, 0]}}', "seq: expected an integer"),
    "seq a bool": ('{"t": 0, "seq": true, "segments": {"LeftHand": [1, 0, 0, 0]}}', "seq: expected an integer"),
    "seq negative": ('{"t": 0, "seq": -1, "segments": {"LeftHand": [1, 0, 0, 0]}}', "seq: expected an integer"),
    "segments a list": ('{"t": 0, "seq": 1, "segments": [[1, 0, 0, 0]]}', "segments: expected an object"),
    "no segments": ('{"t": 0, "seq": 1, "segments": {}}', "at least one"),
    "not a joint name": ('{"t": 0, "seq": 1, "segments": {"{Head}": [1, 0, 0, 0]}}', 'not a joint name'),
    "3 components": ('{"t": 0, "seq": 1, "segments": {"LeftHand": [1, 0, 0]}}', "got 3 items"),
    "string component": ('{"t": 0, "seq": 1, "segments": {"LeftHand": ["1", 0, 0, 0]}}', "must be numbers"),
    "NaN component": ('{"t": 0, "seq": 1, "segments": {"LeftHand": [NaN, 0, 0, 0]}}', "finite"),
    "inf component": ('{"t": 0, "seq": 1, "segments": {"LeftHand": [-Infinity, 0, 0, 0]}}', "finite"),
    "zero quaternion": ('{"t": 0, "seq": 1, "segments": {"LeftHand": [0, 0, 0, 0]}}', "zero quaternion"),
    "non-unit quaternion": ('{"t": 0, "seq": 1, "segments": {"LeftHand": [1, 0.2, 0, 0]}}', "got norm 1.02"),
    "oversize text": (frame() + " " * MAX_MESSAGE_BYTES, "message too large"),
    "oversize bytes": ((frame() + " " * MAX_MESSAGE_BYTES).encode(), "message too large"),
    "oversize multibyte": ('{"t": 0, "note": "' + "é" * (MAX_MESSAGE_BYTES // 2 + 1) + '"}', "message too large"),
}


@pytest.mark.parametrize("name", list(BAD_MESSAGES))
def test_bad_messages_get_one_clear_line(name):
    raw, expected = BAD_MESSAGES[name]
    with pytest.raises(PoseMessageError) as info:
        parse_client_message(raw)
    text = str(info.value)
    assert expected in text
    assert "\n" not in text and len(text) < 300


def test_a_slightly_off_unit_quaternion_is_accepted_but_not_beyond_the_tolerance():
    parse_client_message(frame(LeftHand=[0.0, 0.0, 0.0, 0.991]))
    with pytest.raises(PoseMessageError, match="norm 0.989"):
        parse_client_message(frame(LeftHand=[0.0, 0.0, 0.0, 0.989]))


def test_json_schema_describes_both_messages():
    jsonschema = pytest.importorskip("jsonschema")
    schema = pose_protocol_json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    good = [json.loads(frame(3, 0.1, LeftArm=UNIT, RightHand=UNIT)), {"type": "calibrate"},
            {"type": "pose", "t": 0, "seq": 0, "segments": {"RightForeArm": UNIT}}]
    for message in good:
        assert validator.is_valid(message), message
    bad = [{"t": 0, "seq": 1, "segments": {"{Head}": UNIT}}, {"t": 0, "segments": {"LeftArm": UNIT}},
           {"t": 0, "seq": 1.5, "segments": {"LeftArm": UNIT}}, {"t": 0, "seq": 1, "segments": {}},
           {"t": 0, "seq": 1, "segments": {"LeftArm": [1, 0, 0]}}, {"type": "calibrate", "x": 1},
           {"t": 0, "seq": 1, "segments": {"LeftArm": UNIT}, "extra": True}]
    for message in bad:
        assert not validator.is_valid(message), message
        with pytest.raises(PoseMessageError):
            parse_client_message(json.dumps(message))
    assert json.loads(json.dumps(schema)) == schema  # plain JSON, servable as is


# -------------------------------------------------------------------- source
class FakeClock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(model_path())


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def source(model, clock) -> PoseStreamSource:
    return PoseStreamSource(model, INITIAL_JOINT_ANGLES_RAD, watchdog_s=0.25, clock=clock)


def operator(q: np.ndarray) -> dict[str, list[float]]:
    """The segment quaternions an operator (or a BVH) in joint pose ``q`` streams."""
    return {segment: [float(v) for v in wxyz] for segment, wxyz in joint_angles_to_segments(q).items()}


def pose(seq: int, segments: dict, t: float = 0.0) -> PoseFrame:
    return PoseMessage(t=t, seq=seq, segments=segments).to_frame()


def targets(source: PoseStreamSource) -> np.ndarray:
    return source.command(None).as_array()


Q_REACH = INITIAL_JOINT_ANGLES_RAD + np.array([0.5, 0.2, -0.3, -0.6, 0.4, 0.3, 0.2,
                                               0.3, 0.1, 0.2, -0.4, -0.3, -0.2, 0.1])


def test_uncalibrated_source_holds_the_initial_pose(source):
    source.submit(pose(1, operator(Q_REACH)))
    assert np.allclose(targets(source), INITIAL_JOINT_ANGLES_RAD)
    assert source.status["calibrated"] is False
    assert source.status["uncalibrated_segments"] == list(SEGMENTS)


def test_calibrate_before_any_frame_is_an_error(source):
    with pytest.raises(PoseMessageError, match="no pose frame"):
        source.calibrate()


def test_calibration_maps_the_operator_posture_to_the_initial_pose(source, clock):
    """The operator's calibration posture can be anything; motion relative to it is what counts."""
    rng = np.random.default_rng(0)
    calib_posture = INITIAL_JOINT_ANGLES_RAD + rng.uniform(-0.3, 0.3, size=14)  # T-pose, slouch, ...
    source.submit(pose(1, operator(calib_posture)))
    source.calibrate()
    assert np.allclose(targets(source), INITIAL_JOINT_ANGLES_RAD, atol=1e-9)
    status = source.status
    assert status["calibrated"] and status["segments"] == list(SEGMENTS) and not status["uncalibrated_segments"]


def test_stream_of_the_angles_own_segments_reproduces_them(source, clock):
    """Joint angles -> segment orientations -> JSON -> source -> the same angles (within 1°)."""
    receive_pose_message(source, json.dumps({"t": 0, "seq": 0, "segments": operator(INITIAL_JOINT_ANGLES_RAD)}))
    receive_pose_message(source, '{"type": "calibrate"}')
    for seq, q in enumerate([Q_REACH, INITIAL_JOINT_ANGLES_RAD + 0.1, Q_REACH * 0.9], start=1):
        clock.now_s += 0.02
        receive_pose_message(source, json.dumps({"t": seq * 0.02, "seq": seq, "segments": operator(q)}))
        clock.now_s += 0.005
        limits = source.retargeter.joint_limits_rad
        expected = np.clip(q, limits[:, 0], limits[:, 1])
        assert np.degrees(np.max(np.abs(targets(source) - expected))) < 1.0
    assert source.last_input["seq"] == 3 and set(source.last_input["segments"]) == set(SEGMENTS)


def test_a_partial_one_segment_frame_moves_only_its_joints(source, clock):
    source.submit(pose(1, operator(INITIAL_JOINT_ANGLES_RAD)))
    source.calibrate()
    wrist = INITIAL_JOINT_ANGLES_RAD.copy()
    wrist[12:14] += [0.4, -0.3]  # right j6, j7
    clock.now_s += 0.01
    source.submit(pose(2, {"RightHand": operator(wrist)["RightHand"]}))
    q = targets(source)
    assert np.allclose(q, wrist, atol=1e-9)


def test_phone_style_stream_calibrated_on_one_segment_ignores_others_until_recalibrated(source, clock):
    source.submit(pose(1, {"RightHand": UNIT}))
    source.calibrate()
    clock.now_s += 0.01
    twist = matrix_to_quat(axis_rotation(np.array([1.0, 0.0, 0.0]), 0.3)).tolist()
    source.submit(pose(2, {"LeftHand": twist}))  # never calibrated: ignored
    assert np.allclose(targets(source), INITIAL_JOINT_ANGLES_RAD)
    assert source.status["uncalibrated_segments"] == ["LeftHand"]
    source.submit(pose(3, {"RightHand": twist}))
    moved = np.flatnonzero(np.abs(targets(source) - INITIAL_JOINT_ANGLES_RAD) > 1e-6)
    assert set(moved.tolist()) <= {12, 13} and 12 in moved


def test_watchdog_holds_after_250_ms_without_input(source, clock):
    source.submit(pose(1, operator(INITIAL_JOINT_ANGLES_RAD)))
    source.calibrate()
    clock.now_s += 0.1
    source.submit(pose(2, operator(Q_REACH)))
    clock.now_s += 0.01
    followed = targets(source)
    assert np.degrees(np.max(np.abs(followed - Q_REACH))) < 1.0
    assert source.status["stale"] is False

    clock.now_s += 0.245  # 255 ms since the last frame
    assert np.array_equal(targets(source), followed)
    assert source.status["stale"] is True

    # a frame that arrived but was not used before the watchdog ran out is not applied late
    source.submit(pose(3, operator(INITIAL_JOINT_ANGLES_RAD)), received_at_s=clock.now_s - 0.3)
    assert np.array_equal(targets(source), followed)
    assert source.status["stale"] is True

    clock.now_s += 0.01
    source.submit(pose(4, operator(INITIAL_JOINT_ANGLES_RAD)))
    assert source.status["stale"] is False
    assert np.allclose(targets(source), INITIAL_JOINT_ANGLES_RAD, atol=1e-9)


def test_just_inside_the_watchdog_the_stream_is_followed(source, clock):
    source.submit(pose(1, operator(INITIAL_JOINT_ANGLES_RAD)))
    source.calibrate()
    source.submit(pose(2, operator(Q_REACH)))
    clock.now_s += 0.24
    assert np.degrees(np.max(np.abs(targets(source) - Q_REACH))) < 1.0


def test_older_and_repeated_sequence_numbers_are_ignored_and_counted(source, clock):
    source.submit(pose(10, operator(INITIAL_JOINT_ANGLES_RAD)))
    source.calibrate()
    source.submit(pose(12, operator(Q_REACH)))
    source.submit(pose(11, operator(INITIAL_JOINT_ANGLES_RAD)))  # late, out of order
    source.submit(pose(12, operator(INITIAL_JOINT_ANGLES_RAD)))  # duplicate
    assert np.degrees(np.max(np.abs(targets(source) - Q_REACH))) < 1.0
    status = source.status
    assert (status["last_seq"], status["frames"], status["dropped"]) == (12, 2, 2)


def test_a_new_stream_starts_over_and_holds_until_calibrated(source, clock):
    source.submit(pose(500, operator(INITIAL_JOINT_ANGLES_RAD)))
    source.calibrate()
    source.submit(pose(501, operator(Q_REACH)))
    held = targets(source)
    source.start_stream()  # e.g. the phone page reloaded: its seq starts at 0 again
    status = source.status
    assert {k: status[k] for k in ("calibrated", "stale", "last_seq", "frames", "dropped", "segments",
                                   "uncalibrated_segments", "torso_relative", "segment_map", "unmapped_names")} == {
        "calibrated": False, "stale": True, "last_seq": -1, "frames": 0, "dropped": 0, "segments": [],
        "uncalibrated_segments": [], "torso_relative": False, "segment_map": {}, "unmapped_names": []}
    assert set(status["clipped_fraction"].values()) == {0.0}
    source.submit(pose(0, operator(INITIAL_JOINT_ANGLES_RAD)))
    assert np.array_equal(targets(source), held)
    source.calibrate()
    assert np.allclose(targets(source), INITIAL_JOINT_ANGLES_RAD, atol=1e-9)


def test_commands_carry_the_operator_mode_and_the_source_name(source):
    source.mode = "hard"
    cmd = source.command(None)
    assert cmd.impedance_mode is ImpedanceMode.HARD and cmd.source == "pose_stream"
    with pytest.raises(ValueError):
        source.mode = "floppy"


def test_latency_is_measured_from_arrival_to_the_command_that_used_the_frame(source, clock):
    source.submit(pose(1, operator(INITIAL_JOINT_ANGLES_RAD)))
    source.calibrate()
    targets(source)
    assert source.pop_latencies_s() == []  # the calibration frame came before calibrating
    source.submit(pose(2, operator(Q_REACH)))
    clock.now_s += 0.004
    source.submit(pose(3, operator(Q_REACH)))
    clock.now_s += 0.003
    targets(source)
    targets(source)  # nothing new: no latency sample
    assert source.pop_latencies_s() == pytest.approx([0.007, 0.003])
    assert source.pop_latencies_s() == []


def test_a_frame_without_any_calibrated_segment_yields_no_latency_sample(source, clock):
    source.submit(pose(1, {"RightHand": UNIT}))
    source.calibrate()
    source.submit(pose(2, {"LeftArm": UNIT}))
    targets(source)
    assert source.pop_latencies_s() == []


def test_reset_holds_what_the_world_commands(source, clock):
    from types import SimpleNamespace

    source.reset(SimpleNamespace(commanded_angles_rad=Q_REACH))
    assert np.allclose(targets(source), Q_REACH)


def test_submit_from_a_network_thread_while_the_control_loop_commands(source, clock):
    source.submit(pose(0, operator(INITIAL_JOINT_ANGLES_RAD)))
    source.calibrate()
    frames = [operator(INITIAL_JOINT_ANGLES_RAD + 0.001 * k) for k in range(50)]
    errors: list[BaseException] = []

    def sender() -> None:
        try:
            for seq in range(1, 400):
                source.submit(pose(seq, frames[seq % 50]))
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    thread = threading.Thread(target=sender)
    thread.start()
    while thread.is_alive():
        q = targets(source)
        assert np.all(np.isfinite(q))
    thread.join()
    assert not errors
    assert source.status["frames"] == 400 and source.status["dropped"] == 0


def test_submit_wants_a_validated_message(source):
    with pytest.raises(TypeError):
        source.submit({"t": 0, "seq": 1, "segments": {}})


def test_the_status_reports_per_joint_the_fraction_of_the_last_seconds_at_a_limit(source, clock):
    past_the_elbow_limit = INITIAL_JOINT_ANGLES_RAD.copy()
    past_the_elbow_limit[3] = 2.9  # the left elbow's limit is 2.5 rad
    source.submit(pose(1, operator(INITIAL_JOINT_ANGLES_RAD)))
    source.calibrate()
    seq = 2
    for i in range(60):  # 1 s pinned, then 1 s free
        clock.now_s += 1 / 30
        source.submit(pose(seq, operator(past_the_elbow_limit if i < 30 else Q_REACH)))
        seq += 1
        targets(source)
    fraction = source.status["clipped_fraction"]
    assert fraction["left_j4"] == pytest.approx(0.5, abs=0.05) and fraction["right_j4"] == 0.0
    for _ in range(6 * 30):  # the window is the last 5 s
        clock.now_s += 1 / 30
        source.submit(pose(seq, operator(Q_REACH)))
        seq += 1
        targets(source)
    assert source.status["clipped_fraction"]["left_j4"] == 0.0
