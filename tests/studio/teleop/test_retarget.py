"""Retargeting: segment orientations <-> joint angles, checked against MuJoCo and the demonstrator."""

from __future__ import annotations

import numpy as np
import pytest

import studio  # noqa: F401
import mujoco

from studio.sim.types import JOINT_NAMES
from studio.sim.world import INITIAL_JOINT_ANGLES_RAD, World, WorldConfig, model_path
from studio.teleop.retarget import (
    MOCAP_TO_ROBOT,
    SEGMENTS,
    TORSO_SEGMENT,
    Retargeter,
    axis_rotation,
    joint_angles_to_segments,
    matrix_to_quat,
    quat_to_matrix,
    segments_to_joint_angles,
)
from studio.teleop.scripted import EPISODE_STEPS, ScriptedDemonstrator

_LINK_BODY = {"LeftArm": "left_upper_arm", "LeftForeArm": "left_forearm", "LeftHand": "left_hand",
              "RightArm": "right_upper_arm", "RightForeArm": "right_forearm", "RightHand": "right_hand"}


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(model_path())


@pytest.fixture(scope="module")
def retargeter(model) -> Retargeter:
    return Retargeter(model, INITIAL_JOINT_ANGLES_RAD)


@pytest.fixture(scope="module")
def demonstrator_workspace() -> np.ndarray:
    """Commanded angles of three scripted demonstrations, one per training bed height."""
    commanded = []
    for bed_height_cm, seed in ((59.0, 1), (65.0, 2), (71.0, 3)):
        world = World(WorldConfig(bed_height_cm=bed_height_cm, render=False))
        obs = world.reset()
        demo = ScriptedDemonstrator(world, seed=seed)
        demo.reset(obs)
        for _ in range(EPISODE_STEPS):
            cmd = demo.command(obs)
            commanded.append(cmd.as_array())
            obs = world.step(cmd)
        world.close()
    return np.array(commanded)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return quat_to_matrix(q / np.linalg.norm(q))


def test_quaternion_matrix_conversions_are_inverse():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    back = matrix_to_quat(quat_to_matrix(q))
    # same rotation: q and -q are equal
    assert np.allclose(np.abs(np.sum(back * q, axis=1)), 1.0, atol=1e-12)
    assert np.allclose(quat_to_matrix(q) @ np.swapaxes(quat_to_matrix(q), -1, -2), np.eye(3), atol=1e-12)


def test_link_rotations_match_mujoco_forward_kinematics(model, retargeter):
    data = mujoco.MjData(model)
    qadr = [model.jnt_qposadr[model.joint(n).id] for n in JOINT_NAMES]
    rng = np.random.default_rng(1)
    limits = retargeter.joint_limits_rad
    for _ in range(20):
        q = rng.uniform(limits[:, 0], limits[:, 1])
        data.qpos[qadr] = q
        mujoco.mj_kinematics(model, data)
        rotations = retargeter.link_rotations(q)
        for segment, body in _LINK_BODY.items():
            assert np.allclose(rotations[segment], data.xmat[model.body(body).id].reshape(3, 3), atol=1e-12), segment


def test_zero_pose_is_the_identity_in_every_segment():
    for segment, wxyz in joint_angles_to_segments(np.zeros(14)).items():
        assert np.allclose(wxyz, [1, 0, 0, 0], atol=1e-12), segment


def test_round_trip_within_one_degree_over_the_demonstrator_workspace(retargeter, demonstrator_workspace):
    reference = retargeter.joint_angles_to_segments(INITIAL_JOINT_ANGLES_RAD)
    rows = np.linspace(0, len(demonstrator_workspace) - 1, 200).astype(int)
    worst_rad = 0.0
    for q in demonstrator_workspace[rows]:
        back = retargeter.retarget(retargeter.joint_angles_to_segments(q), reference)
        worst_rad = max(worst_rad, float(np.max(np.abs(back - q))))
    assert np.degrees(worst_rad) < 1.0


def test_round_trip_along_an_episode_keeps_continuity(retargeter, demonstrator_workspace):
    """Fed frame by frame, each retarget seeded with the previous result, like the live source."""
    reference = retargeter.joint_angles_to_segments(INITIAL_JOINT_ANGLES_RAD)
    q_prev = INITIAL_JOINT_ANGLES_RAD
    for q in demonstrator_workspace[:EPISODE_STEPS:2]:
        q_prev = retargeter.retarget(retargeter.joint_angles_to_segments(q), reference, q_prev)
        assert np.degrees(np.max(np.abs(q_prev - q))) < 1.0


def test_sensor_mounting_and_calibration_posture_offsets_cancel(retargeter, demonstrator_workspace):
    """IMUs strapped on at any angle: a fixed segment-to-sensor rotation drops out of q(t)·q_ref⁻¹."""
    rng = np.random.default_rng(2)
    mounting = {s: _random_rotation(rng) for s in SEGMENTS}

    def sensor_frame(q: np.ndarray) -> dict[str, np.ndarray]:
        return {s: matrix_to_quat(quat_to_matrix(wxyz) @ mounting[s])
                for s, wxyz in retargeter.joint_angles_to_segments(q).items()}

    reference = sensor_frame(INITIAL_JOINT_ANGLES_RAD)
    for q in demonstrator_workspace[::37]:
        assert np.degrees(np.max(np.abs(retargeter.retarget(sensor_frame(q), reference) - q))) < 1.0


def _mocap_rotation(axis_mocap: list[float], angle_deg: float) -> np.ndarray:
    return matrix_to_quat(axis_rotation(np.asarray(axis_mocap, dtype=float), np.radians(angle_deg)))


@pytest.fixture(scope="module")
def from_zero(model) -> Retargeter:
    """Calibrated at the zero pose (arms hanging, palms forward): joint angles = plain rotations."""
    return Retargeter(model, np.zeros(14))


_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def test_mocap_world_axes_map_to_the_robot(from_zero):
    """y-up, facing +z mocap motions: arms forward -> j1, arms out to the side -> j2, on both sides."""
    reference = {s: _IDENTITY for s in SEGMENTS}
    # swing the hanging upper arms forward (toward +z) by 60°: a rotation about mocap -x
    forward = _mocap_rotation([-1, 0, 0], 60)
    q = from_zero.retarget({"LeftArm": forward, "RightArm": forward}, reference)
    assert np.degrees(q) == pytest.approx([60, 0, 0, 0, 0, 0, 0] * 2, abs=1e-6)
    # the operator's left arm out to their left (+x), the right arm out to their right (-x)
    q = from_zero.retarget({"LeftArm": _mocap_rotation([0, 0, 1], 30),
                            "RightArm": _mocap_rotation([0, 0, -1], 30)}, reference)
    assert np.degrees(q) == pytest.approx([0, 30, 0, 0, 0, 0, 0] * 2, abs=1e-6)
    # a twist of the upper arm about its length (mocap y): j3, one way on the left, mirrored on the right
    q = from_zero.retarget({"LeftArm": _mocap_rotation([0, 1, 0], 25),
                            "RightArm": _mocap_rotation([0, -1, 0], 25)}, reference)
    assert np.degrees(q) == pytest.approx([0, 0, 25, 0, 0, 0, 0] * 2, abs=1e-6)
    # the forearm raised forward (elbow flexion j4); the hand pitched (j6) relative to it
    q = from_zero.retarget({"LeftForeArm": forward, "LeftHand": _mocap_rotation([-1, 0, 0], 80)}, reference)
    assert np.degrees(q[:7]) == pytest.approx([0, 0, 0, 60, 0, 20, 0], abs=1e-6)


def test_hand_pitch_from_the_initial_pose_moves_only_the_wrist():
    """From the real initial pose a world-lateral pitch is mostly j6; the arm's tilt leaks a little into j7."""
    reference = {s: _IDENTITY for s in SEGMENTS}
    q0 = INITIAL_JOINT_ANGLES_RAD
    for hand, j6 in (("LeftHand", 5), ("RightHand", 12)):
        q = segments_to_joint_angles({hand: _mocap_rotation([1, 0, 0], 20)}, reference)
        assert np.degrees(abs(q[j6] - q0[j6])) == pytest.approx(20, abs=2.0)
        assert np.degrees(abs(q[j6 + 1] - q0[j6 + 1])) < 5.0
        assert np.allclose(np.delete(q - q0, [j6, j6 + 1]), 0.0, atol=1e-9)


def test_missing_segments_keep_the_initial_angles_relative_to_their_parent(from_zero):
    q = from_zero.retarget({"RightArm": _mocap_rotation([-1, 0, 0], 40)}, {"RightArm": _IDENTITY})
    assert np.degrees(q) == pytest.approx([0] * 7 + [40, 0, 0, 0, 0, 0, 0], abs=1e-6)


def test_angles_are_clipped_to_the_joint_limits(from_zero):
    reference = {s: _IDENTITY for s in SEGMENTS}
    # hyperextend the elbow by 30° (forearm swung back, about mocap +x) and flick the wrist far
    q = from_zero.retarget({"LeftForeArm": _mocap_rotation([1, 0, 0], 30),
                            "LeftHand": _mocap_rotation([-1, 0, 0], 120)}, reference)
    lo, hi = from_zero.joint_limits_rad[:, 0], from_zero.joint_limits_rad[:, 1]
    assert np.all(q >= lo) and np.all(q <= hi)
    assert q[3] == pytest.approx(lo[3])  # elbow held straight at its limit
    assert q[5] == pytest.approx(hi[5])  # wrist pitch at its limit


def test_model_without_the_expected_arm_is_refused():
    bad = mujoco.MjModel.from_xml_string("""
    <mujoco><worldbody>
      <body name="robot_torso">
        <body name="left_upper_arm"><joint name="left_j1" axis="1 0 0"/><geom size="0.1"/></body>
      </body>
    </worldbody></mujoco>""")
    with pytest.raises(ValueError, match="left_upper_arm"):
        Retargeter(bad, INITIAL_JOINT_ANGLES_RAD)


# ------------------------------------------------------------- the torso segment
def _turned(segments: dict[str, np.ndarray], rot_mocap: np.ndarray) -> dict[str, np.ndarray]:
    return {s: matrix_to_quat(rot_mocap @ quat_to_matrix(q)) for s, q in segments.items()}


def test_a_torso_turn_of_180_degrees_moves_no_robot_joint(retargeter):
    """A performer who turns round (and leans) with the arms still: the arms follow the torso."""
    q = INITIAL_JOINT_ANGLES_RAD + np.array([0.5, 0.2, -0.3, -0.6, 0.4, 0.3, 0.2,
                                             0.3, 0.1, 0.2, -0.4, -0.3, -0.2, 0.1])
    reference = {**joint_angles_to_segments(INITIAL_JOINT_ANGLES_RAD), TORSO_SEGMENT: np.array([1.0, 0, 0, 0])}
    still = {**joint_angles_to_segments(q), TORSO_SEGMENT: np.array([1.0, 0, 0, 0])}
    expected = retargeter.retarget(still, reference)
    np.testing.assert_allclose(expected, q, atol=np.radians(1.0))
    prev, worst, y_up = expected, 0.0, np.array([0.0, 1.0, 0.0])
    for yaw_deg in np.linspace(0.0, 180.0, 37):
        turn = axis_rotation(y_up, np.radians(yaw_deg)) @ axis_rotation(np.array([1.0, 0, 0]),
                                                                       np.radians(15.0 * yaw_deg / 180.0))
        prev = retargeter.retarget(_turned(still, turn), reference, prev)
        worst = max(worst, float(np.degrees(np.max(np.abs(prev - expected)))))
    assert worst < 2.0
    # without the torso segment the same turn swings the arms (the world is the reference)
    no_torso = {s: v for s, v in still.items() if s != TORSO_SEGMENT}
    turned = retargeter.retarget(_turned(no_torso, axis_rotation(y_up, np.pi)),
                                 {s: v for s, v in reference.items() if s != TORSO_SEGMENT})
    assert np.degrees(np.max(np.abs(turned - expected))) > 30.0


# ------------------------------------------------------------ calibration poses
def test_tpose_and_apose_put_the_upper_arms_out_elbows_straight_palms_down(retargeter):
    for pose, down_deg in (("tpose", 0.0), ("apose", 45.0)):
        q = retargeter.calibration_pose_rad(pose)
        links = retargeter.link_rotations(q)
        for side, out_x in (("Left", -1.0), ("Right", 1.0)):  # robot world: its left is -x
            along = np.array([out_x * np.cos(np.radians(down_deg)), 0.0, -np.sin(np.radians(down_deg))])
            for segment in (f"{side}Arm", f"{side}ForeArm", f"{side}Hand"):
                np.testing.assert_allclose(links[segment] @ [0, 0, -1], along, atol=1e-9)
            palm = links[f"{side}Hand"] @ [0, 1, 0]
            assert palm[2] < -0.7  # facing down
        lo, hi = retargeter.joint_limits_rad.T
        assert np.all((q >= lo) & (q <= hi))


def test_a_measured_pose_gives_back_the_angles_that_point_the_bones(retargeter):
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = INITIAL_JOINT_ANGLES_RAD.copy()
        for first in (0, 7):
            q[first:first + 4] = [rng.uniform(-0.8, 2.0), rng.uniform(0.0, 1.4), rng.uniform(-1.2, 1.2),
                                  rng.uniform(0.4, 2.3)]
            q[first + 4:first + 7] = 0.0
        links = retargeter.link_rotations(q)
        bones = {s: MOCAP_TO_ROBOT.T @ (links[s] @ [0, 0, -1])
                 for s in ("LeftArm", "LeftForeArm", "RightArm", "RightForeArm")}
        np.testing.assert_allclose(retargeter.calibration_pose_rad("measured", bones), q, atol=1e-6)
    # no bones: the initial pose; an unknown pose name: refused
    np.testing.assert_allclose(retargeter.calibration_pose_rad("measured", {}), INITIAL_JOINT_ANGLES_RAD)
    with pytest.raises(ValueError, match="expected one of initial, tpose"):
        retargeter.calibration_pose_rad("ipose")
