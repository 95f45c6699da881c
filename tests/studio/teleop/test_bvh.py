"""BVH replay: parsing, segment orientations, the shipped reach-and-lift file driving a World, `studio stream-bvh`."""

from __future__ import annotations

import importlib.util
import json
import socket
from http import HTTPStatus
from pathlib import Path

import numpy as np
import pytest

from loopback_ws import LoopbackServer

from studio.commands.main import main as studio_main
from studio.server.routes.pose_ws import receive_pose_message
from studio.sim.world import INITIAL_JOINT_ANGLES_RAD, World, WorldConfig
from studio.teleop.bvh import (
    BvhError,
    BvhJoint,
    format_bvh,
    load_bvh,
    matrix_to_euler_zxy_deg,
    parse_bvh,
    shipped_bvh_path,
)
from studio.teleop.exceptions import PoseMessageError
from studio.teleop.pose_stream import SEGMENTS, PoseStreamSource
from studio.teleop.retarget import axis_rotation, default_retargeter, matrix_to_quat, quat_to_matrix

X, Y, Z = np.eye(3)


def rot(axis: np.ndarray, deg: float) -> np.ndarray:
    return axis_rotation(axis, np.radians(deg))


def same_rotation(wxyz: np.ndarray, matrix: np.ndarray) -> bool:
    return bool(np.allclose(quat_to_matrix(wxyz), matrix, atol=1e-9))


TWO_JOINTS = """HIERARCHY
ROOT Hips
{
  OFFSET 0 90 0
  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
  JOINT mixamorig:LeftArm
  {
    OFFSET 20 25 0
    CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
    JOINT LeftForeArm
    {
      OFFSET 0 -38 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 -36 0
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.02
0 90 0  90 0 0   1 2 3  30 0 0   0 0 0
5 91 0  0 0 0    1 2 3  10 20 30  40 50 60
"""


# -------------------------------------------------------------------- parsing
def test_parse_honours_channel_order_and_hierarchy():
    motion = parse_bvh(TWO_JOINTS)
    assert [j.name for j in motion.joints] == ["Hips", "mixamorig:LeftArm", "LeftForeArm"]
    assert motion.segments == ("LeftArm", "LeftForeArm")
    assert motion.n_frames == 2 and motion.frame_rate_hz == pytest.approx(50.0)
    assert motion.joints[2].end_site == (0.0, -36.0, 0.0)
    q = motion.segment_orientations_wxyz()
    # frame 0: hips turned 90° about y, arm 30° about x in the hips' frame, forearm straight
    assert same_rotation(q["LeftArm"][0], rot(Y, 90) @ rot(X, 30))
    assert same_rotation(q["LeftForeArm"][0], rot(Y, 90) @ rot(X, 30))
    # frame 1: arm channels in XYZ order, forearm in ZXY order: R = Rz · Rx · Ry
    arm = rot(X, 10) @ rot(Y, 20) @ rot(Z, 30)
    assert same_rotation(q["LeftArm"][1], arm)
    assert same_rotation(q["LeftForeArm"][1], arm @ rot(Z, 40) @ rot(X, 50) @ rot(Y, 60))


def test_pose_frames_follow_the_frame_rate_and_loop_on():
    motion = parse_bvh(TWO_JOINTS)
    once = list(motion.pose_frames())
    assert [(m.seq, m.t) for m in once] == [(0, 0.0), (1, 0.02)]
    assert set(once[0].segments) == {"LeftArm", "LeftForeArm"}
    looped = motion.pose_frames(loop=True, start_seq=10)
    first_five = [next(looped) for _ in range(5)]
    assert [m.seq for m in first_five] == [10, 11, 12, 13, 14]
    assert [m.t for m in first_five] == pytest.approx([0.0, 0.02, 0.04, 0.06, 0.08])
    assert first_five[2].segments == first_five[0].segments


@pytest.mark.parametrize("text, expected", [
    ("ROOT Hips {}", "not a BVH file"),
    (TWO_JOINTS.split("MOTION")[0], "no MOTION section"),
    (TWO_JOINTS.replace("Zrotation Xrotation Yrotation", "Zrotation Xrotation Wrotation"), "unknown channel 'Wrotation'"),
    (TWO_JOINTS.replace("CHANNELS 3", "CHANNELS three"), "expected a count"),
    (TWO_JOINTS.replace("OFFSET 0 -38 0", "OFFSET 0 x 0"), "expected a number"),
    (TWO_JOINTS.replace("40 50 60", "40 50"), "got 29"),
    (TWO_JOINTS.replace("40 50 60", "40 50 sixty"), "expected numbers"),
    (TWO_JOINTS.replace("40 50 60", "40 50 nan"), "NaN"),
    (TWO_JOINTS.replace("Frame Time: 0.02", "Frame Time: 0"), "Frame Time must be positive"),
    (TWO_JOINTS.replace("Frames: 2", "Frames: -2"), "positive frame count"),
    (TWO_JOINTS.replace("  }\n}\nMOTION", "  }\nMOTION"), "hierarchy ends early"),
])
def test_malformed_files_raise_a_clear_error(text, expected):
    with pytest.raises(BvhError, match=expected) as info:
        parse_bvh(text, source="take.bvh")
    assert str(info.value).startswith("take.bvh: ")


def test_a_file_without_segments_yields_no_messages():
    text = TWO_JOINTS.replace("mixamorig:LeftArm", "Chest").replace("LeftForeArm", "Belly")
    with pytest.raises(BvhError, match="none of the joints maps to a pose-stream segment") as info:
        next(parse_bvh(text).pose_frames())
    assert "the file's joints: Hips, Chest, Belly" in str(info.value)


def test_writer_and_reader_round_trip():
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(20, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    rotations = matrix_to_quat(np.array([rot(a, d) for a, d in zip(axes, rng.uniform(-170, 170, 20))]))
    zxy = matrix_to_euler_zxy_deg(quat_to_matrix(rotations))
    joints = (BvhJoint("Hips", -1, (0.0, 0.0, 0.0), ("Zrotation", "Xrotation", "Yrotation")),
              BvhJoint("RightHand", 0, (0.0, -10.0, 0.0), ("Zrotation", "Xrotation", "Yrotation"), end_site=(0, -5, 0)))
    frames = np.column_stack([np.zeros((20, 3)), zxy])
    motion = parse_bvh(format_bvh(joints, 1 / 60, frames, decimals=6))
    assert motion.frame_rate_hz == pytest.approx(60.0, rel=1e-6)
    back = motion.segment_orientations_wxyz()["RightHand"]
    assert np.allclose(np.abs(np.sum(back * rotations, axis=1)), 1.0, atol=1e-9)


# ------------------------------------------------------------ the shipped file
@pytest.fixture(scope="module")
def shipped():
    return load_bvh(shipped_bvh_path())


def test_shipped_file_has_all_segments_and_starts_in_the_initial_pose(shipped):
    assert shipped.segments == (*SEGMENTS, "Spine")  # the Spine both arms hang from is the torso
    assert shipped.frame_rate_hz == pytest.approx(30.0, rel=1e-4)
    assert 10.0 < shipped.duration_s < 20.0
    orientations = shipped.segment_orientations_wxyz()
    # frame 0 is the pose that calibration stands for: the robot's initial pose, arm for arm
    implied = default_retargeter().joint_angles_to_segments(INITIAL_JOINT_ANGLES_RAD)
    for segment in SEGMENTS:
        assert np.degrees(np.arccos(min(1.0, abs(np.dot(orientations[segment][0], implied[segment]))))) * 2 < 0.1


def test_the_generator_writes_the_angles_it_is_given(tmp_path):
    """The authoring script's motion_frames -> BVH -> retargeting gives back its joint angles."""
    spec = importlib.util.spec_from_file_location(
        "make_reach_and_lift", Path(shipped_bvh_path()).with_name("make_reach_and_lift.py"))
    generator = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(generator)
    times_s = np.array([0.0, 1.0, 2.0])
    angles = np.vstack([INITIAL_JOINT_ANGLES_RAD, INITIAL_JOINT_ANGLES_RAD + 0.3, INITIAL_JOINT_ANGLES_RAD - 0.2])
    frames = generator.motion_frames(times_s, angles)
    path = tmp_path / "take.bvh"
    path.write_text(format_bvh(generator.skeleton(), 1 / generator.FRAME_RATE_HZ, frames))
    motion = load_bvh(path)
    orientations = motion.segment_orientations_wxyz()
    reference = {s: q[0] for s, q in orientations.items()}
    retargeter = default_retargeter()
    for frame, t in ((30, 1.0), (60, 2.0)):
        q = retargeter.retarget({s: o[frame] for s, o in orientations.items()}, reference)
        expected = np.clip(angles[int(t)], retargeter.joint_limits_rad[:, 0], retargeter.joint_limits_rad[:, 1])
        assert np.degrees(np.max(np.abs(q - expected))) < 0.01


def test_streaming_the_shipped_file_reaches_down_to_the_bed_and_lifts(shipped):
    """BVH -> pose frames -> PoseStreamSource -> World: the left hand goes down beside the
    neck, then the upper body comes up (the operator switches to hard for the lift)."""
    world = World(WorldConfig(bed_height_cm=65.0, render=False))
    obs = world.reset()
    now = {"s": 0.0}
    source = PoseStreamSource(world.model, INITIAL_JOINT_ANGLES_RAD, clock=lambda: now["s"])
    messages = list(shipped.pose_frames())
    source.submit(messages[0])
    source.calibrate()
    source.reset(obs)
    heights, pitches, pending = [], [], 1
    for _ in range(int(shipped.duration_s / 0.05)):
        now["s"] = obs.time_s
        while pending < len(messages) and messages[pending].t <= now["s"] + 1e-9:
            source.submit(messages[pending])
            pending += 1
        if obs.time_s >= 8.2:  # the demonstration this file was made from switches at ~7.2 s + the 1 s lead
            source.mode = "hard"
        obs = world.step(source.command(obs))
        truth = world.truth()
        heights.append(truth.left_palm_pos_m[2] - truth.bed_height_m)
        pitches.append(np.degrees(truth.torso_pitch_rad))
    world.close()
    heights = np.array(heights)
    lowest = int(np.argmin(heights))
    assert heights[0] > 0.4  # starts with the hands raised
    assert heights[lowest] < 0.06  # down at the mattress
    assert heights[-1] - heights[lowest] > 0.25  # and back up with the person
    assert max(pitches) > 20.0  # the upper body is raised (SPEC §10 lifting threshold)
    assert source.status["calibrated"] and source.status["dropped"] == 0


# ------------------------------------------------------------- studio stream-bvh
class PoseServer(LoopbackServer):
    """A tiny pose-stream server on loopback feeding a PoseStreamSource.

    Args:
        reject_seq: Answer the frame with this seq with an error (as the studio server would).
        close_after: Close the connection (code 1008) after this many messages.
        token: Refuse the handshake (403) unless the request carries it.
    """

    def __init__(self, reject_seq: int | None = None, close_after: int | None = None, token: str | None = None):
        super().__init__()
        self.reject_seq, self.close_after, self.token = reject_seq, close_after, token
        self.raw: list[str] = []
        self.requests: list[tuple[str, object]] = []  # (path with query, headers)

    def process_request(self, connection, request):
        self.requests.append((request.path, request.headers))
        if self.token and f"token={self.token}" not in request.path:
            return connection.respond(HTTPStatus.FORBIDDEN, "token required\n")
        return None

    async def handler(self, ws) -> None:
        async for raw in ws:
            self.raw.append(raw)
            try:
                msg = receive_pose_message(self.source, raw)
                if self.reject_seq is not None and getattr(msg, "seq", None) == self.reject_seq:
                    raise PoseMessageError(f"frame {self.reject_seq} rejected by the test server")
            except PoseMessageError as exc:
                await ws.send(json.dumps({"type": "error", "code": "invalid", "error": str(exc)}))
            # as the studio server: a frame before the calibrate is held and says so, the calibrate is answered
            if json.loads(raw).get("type") == "calibrate":
                await ws.send(json.dumps({"type": "status", "code": "calibrated", "error": "", "detail": {}}))
            elif not self.source.status["calibrated"]:
                await ws.send(json.dumps({"type": "error", "code": "not_calibrated", "error": "frame held: not calibrated"}))
            await ws.send(json.dumps({"type": "status", "code": "status", "error": "", "detail": {}}))
            if self.close_after is not None and len(self.raw) >= self.close_after:
                await ws.close(1008, "test server says stop")
                return


@pytest.fixture
def tiny_bvh(tmp_path, shipped) -> Path:
    """The first 12 frames of the shipped file."""
    path = tmp_path / "tiny.bvh"
    path.write_text(format_bvh(shipped.joints, shipped.frame_time_s, shipped.frames[:12]))
    return path


def test_stream_bvh_streams_the_shipped_file_and_calibrates_on_frame_0(capsys):
    with PoseServer() as server:
        code = studio_main(["stream-bvh", "--url", server.url, "--rate-scale", "25"])
        final = server.source.command(None).as_array()
    assert code == 0
    shipped_motion = load_bvh(shipped_bvh_path())
    frames = [json.loads(r) for r in server.raw]
    assert frames[1]["type"] == "calibrate" and frames[1]["pose"] == "measured"  # from the file's bones
    assert [f["seq"] for f in frames if "seq" in f] == list(range(shipped_motion.n_frames))
    assert set(frames[0]) == {"t", "seq", "segments"} and set(frames[0]["segments"]) == {*SEGMENTS, "Spine"}
    status = server.source.status
    assert status["calibrated"] and status["frames"] == shipped_motion.n_frames and status["dropped"] == 0
    # the robot ends where the file's last frame puts it
    orientations = shipped_motion.segment_orientations_wxyz()
    expected = default_retargeter().retarget({s: q[-1] for s, q in orientations.items()},
                                             {s: q[0] for s, q in orientations.items()})
    assert np.degrees(np.max(np.abs(final - expected))) < 0.01
    assert f"streamed {shipped_motion.n_frames} frames" in capsys.readouterr().out


def test_stream_bvh_paces_frames_at_the_file_rate(tiny_bvh):
    import time

    with PoseServer() as server:
        start = time.monotonic()
        assert studio_main(["stream-bvh", str(tiny_bvh), "--url", server.url, "--rate-scale", "2"]) == 0
        elapsed = time.monotonic() - start
    # 12 frames at 30 Hz played twice as fast: 11 intervals of 1/60 s, plus the 0.2 s wait for replies
    assert 11 / 60 <= elapsed < 11 / 60 + 2.0


def test_stream_bvh_prints_server_error_replies(tiny_bvh, capsys):
    with PoseServer(reject_seq=4) as server:
        assert studio_main(["stream-bvh", str(tiny_bvh), "--url", server.url, "--rate-scale", "20"]) == 0
    err = capsys.readouterr().err
    assert "server error [invalid]: frame 4 rejected by the test server" in err
    assert "status" not in err  # status chatter is not printed
    assert "not_calibrated" not in err  # the calibration frame is held before the calibrate, as it must be


def test_stream_bvh_loops_until_the_server_hangs_up(tiny_bvh, capsys):
    with PoseServer(close_after=30) as server:
        code = studio_main(["stream-bvh", str(tiny_bvh), "--url", server.url, "--loop", "--rate-scale", "20"])
    assert code == 2
    seqs = [json.loads(r).get("seq") for r in server.raw]
    assert [s for s in seqs if s is not None][:25] == list(range(25))  # seq goes on across laps
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("note: the HTTP API at")  # a bare pose server: nothing to select or watch, said once
    err = err[1:]
    assert len(err) == 1 and "server closed the connection" in err[0] and "test server says stop" in err[0]


def test_stream_bvh_sends_the_token(tiny_bvh, capsys):
    with PoseServer(token="s3cret") as server:
        assert studio_main(["stream-bvh", str(tiny_bvh), "--url", server.url, "--token", "s3cret",
                            "--rate-scale", "20"]) == 0
        path, headers = server.requests[-1]
        assert "token=s3cret" in path and headers.get("Authorization") == "Bearer s3cret"
        assert studio_main(["stream-bvh", str(tiny_bvh), "--url", server.url]) == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith("note: ")]
    assert err == [f"studio stream-bvh: error: server at {server.url} refused the connection: HTTP 403 "
                   "(wrong or missing --token?)"]


def test_stream_bvh_to_an_unreachable_server_fails_with_one_line(tiny_bvh, capsys):
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]  # free once closed: nothing listens there
    code = studio_main(["stream-bvh", str(tiny_bvh), "--url", f"ws://127.0.0.1:{port}/ws/pose"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"studio stream-bvh: error: cannot connect to ws://127.0.0.1:{port}")


@pytest.mark.parametrize("args, expected", [
    (["missing.bvh"], "cannot read missing.bvh"),
    (["--rate-scale", "0"], "--rate-scale must be a positive number"),
    (["--url", "http://127.0.0.1:1/ws/pose"], "not a WebSocket URL"),
    (["--calibrate-frame", "100000"], "--calibrate-frame must be a frame of"),
    (["--map", "LeftArm"], "--map expects JOINT=SEGMENT"),
    (["--map", "LeftArm=Head"], "expected one of LeftArm"),
    (["--map", "Elbow=LeftForeArm"], "'Elbow', which the file does not have; its joints: Hips, Spine"),
    (["--calibrate-pose", "frame0", "--calibrate-frame", "3"], "--calibrate-pose frame0 calibrates on frame 0"),
])
def test_stream_bvh_user_errors(args, expected, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert studio_main(["stream-bvh", *args]) == 2
    assert expected in capsys.readouterr().err


# ------------------------------------------------------- calibration on real clips
def _tpose_walk(n_frames: int = 90, tpose_at: int = 0, heading_deg: float = 0.0) -> str:
    """An Axis-named clip whose rest pose is a T-pose: frame ``tpose_at`` holds it, the others walk
    (arms hanging and swinging, elbows bent 15-45°, the body turning ±20°)."""
    joints = [BvhJoint("Hips", -1, (0.0, 90.0, 0.0), ("Xposition", "Yposition", "Zposition") + _ZXY),
              BvhJoint("Spine", 0, (0.0, 15.0, 0.0), _ZXY),
              BvhJoint("Spine1", 1, (0.0, 15.0, 0.0), _ZXY)]
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        base = len(joints)
        joints += [BvhJoint(f"{side}Shoulder", 2, (sign * 5.0, 10.0, 0.0), _ZXY),
                   BvhJoint(f"{side}Arm", base, (sign * 15.0, 0.0, 0.0), _ZXY),
                   BvhJoint(f"{side}ForeArm", base + 1, (sign * 28.0, 0.0, 0.0), _ZXY),
                   BvhJoint(f"{side}Hand", base + 2, (sign * 26.0, 0.0, 0.0), _ZXY, end_site=(sign * 18.0, 0, 0))]
    rows = []
    for i in range(n_frames):
        phase = 2 * np.pi * i / 30.0
        locals_ = {j.name: np.eye(3) for j in joints}
        locals_["Hips"] = rot(Y, heading_deg)
        if i != tpose_at:
            locals_["Hips"] = rot(Y, heading_deg + 20.0 * np.sin(phase / 3))
            for side, sign in (("Left", 1.0), ("Right", -1.0)):
                swing = 20.0 * np.sin(phase) * sign
                locals_[f"{side}Arm"] = rot(X, swing) @ rot(Z, -90.0 * sign)
                elbow = 30.0 + 15.0 * np.sin(phase + sign)
                locals_[f"{side}ForeArm"] = rot(Y, -elbow * sign)
        row = [0.0, 90.0, 0.0]
        for j in joints:
            row += list(matrix_to_euler_zxy_deg(locals_[j.name]))
        rows.append(row)
    return format_bvh(joints, 1 / 30, np.array(rows))


_ZXY = ("Zrotation", "Xrotation", "Yrotation")


def _targets_deg(motion, pose: str, facing: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """The 14 targets (degrees) a pose-stream source calibrated on frame 0 as ``pose`` gives for the other frames."""
    now = {"s": 0.0}
    source = PoseStreamSource(default_retargeter_model(), INITIAL_JOINT_ANGLES_RAD, clock=lambda: now["s"])
    frames = list(motion.pose_frames(facing=facing))
    bones = motion.bone_directions(0, facing=facing) if pose == "measured" else None
    source.submit(frames[0])
    source.calibrate(pose, bones)
    targets = []
    for frame in frames[1:]:
        now["s"] = frame.t
        source.submit(frame)
        targets.append(np.degrees(source.command(None).as_array()))
    return np.array(targets), source.status


def _elbow_targets_deg(motion, pose: str) -> tuple[np.ndarray, dict]:
    targets, status = _targets_deg(motion, pose)
    return targets[:, [3, 10]], status


def default_retargeter_model():
    import mujoco

    from studio.sim.world import model_path

    return mujoco.MjModel.from_xml_path(model_path())


def test_a_tpose_calibration_leaves_the_elbow_off_its_limit_and_follows_the_forearm():
    motion = parse_bvh(_tpose_walk())
    upper_limit_deg = np.degrees(2.5)
    truth = np.array([[30.0 + 15.0 * np.sin(2 * np.pi * i / 30.0 + s) for s in (1.0, -1.0)]
                      for i in range(1, motion.n_frames)])
    for pose in ("tpose", "measured"):
        elbows, status = _elbow_targets_deg(motion, pose)
        assert status["torso_relative"] is True and status["calibration_pose"] == pose
        assert np.all((elbows > 1.0) & (elbows < upper_limit_deg - 1.0)), pose
        assert np.max(np.abs(elbows - truth)) < 3.0, pose  # the elbow angle is the forearm's, not 140° + Δ
        assert status["clipped_fraction"]["left_j4"] == 0.0 and status["clipped_fraction"]["right_j4"] == 0.0
    # calibrating the same clip as if frame 0 were the robot's initial pose pins the elbows
    elbows, status = _elbow_targets_deg(motion, "initial")
    assert np.mean(np.isclose(elbows, upper_limit_deg, atol=0.5)) > 0.9
    assert status["clipped_fraction"]["left_j4"] > 0.9


def test_stream_bvh_calibrates_on_the_frame_and_pose_it_is_given(tmp_path):
    path = tmp_path / "walk.bvh"
    path.write_text(_tpose_walk(n_frames=20, tpose_at=7))
    with PoseServer() as server:
        assert studio_main(["stream-bvh", str(path), "--url", server.url, "--rate-scale", "20",
                            "--calibrate-frame", "7", "--calibrate-pose", "tpose"]) == 0
        status = server.source.status
        final = server.source.command(None).as_array()
    sent = [json.loads(r) for r in server.raw]
    assert sent[1] == {"type": "calibrate", "pose": "tpose"}
    assert sent[0]["seq"] == 0 and [f["seq"] for f in sent[2:]] == list(range(1, 21))
    assert status["calibrated"] and status["calibration_pose"] == "tpose" and status["torso_relative"]
    assert 10.0 < np.degrees(final[3]) < 50.0


def test_stream_bvh_maps_joints_it_is_told_to(tmp_path, capsys):
    text = _tpose_walk(n_frames=6).replace("LeftArm", "Oberarm_links")
    path = tmp_path / "renamed.bvh"
    path.write_text(text)
    with PoseServer() as server:
        assert studio_main(["stream-bvh", str(path), "--url", server.url, "--rate-scale", "20",
                            "--map", "Oberarm_links=LeftArm"]) == 0
    assert "LeftArm" in json.loads(server.raw[0])["segments"]
    assert "LeftArm=Oberarm_links" in capsys.readouterr().out


def test_a_clip_facing_another_way_is_turned_to_face_plus_z_at_the_calibration_frame():
    straight = parse_bvh(_tpose_walk(n_frames=40))
    turned = parse_bvh(_tpose_walk(n_frames=40, heading_deg=90.0))
    expected, _ = _targets_deg(straight, "measured")
    facing = turned.facing_correction(0)
    np.testing.assert_allclose(facing @ [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], atol=1e-9)  # facing +x, turned to +z
    got, _ = _targets_deg(turned, "measured", facing)
    assert np.max(np.abs(got - expected)) < 0.5
    uncorrected, _ = _targets_deg(turned, "measured")  # calibration takes the mocap world's +z as forward
    assert np.max(np.abs(uncorrected - expected)) > 10.0


def test_stream_bvh_frame0_calibrates_on_the_performers_own_pose_in_the_first_frame(tmp_path):
    path = tmp_path / "walk.bvh"
    path.write_text(_tpose_walk(n_frames=8, tpose_at=0))
    with PoseServer() as server:
        assert studio_main(["stream-bvh", str(path), "--url", server.url, "--rate-scale", "20",
                            "--calibrate-pose", "frame0"]) == 0
        status = server.source.status
    sent = [json.loads(r) for r in server.raw]
    calibrate = next(m for m in sent if m.get("type") == "calibrate")
    assert calibrate["pose"] == "measured" and "bones" in calibrate and sent[0]["seq"] == 0
    assert status["calibrated"] and status["calibration_pose"] == "measured"
