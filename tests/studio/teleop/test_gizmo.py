"""Gizmo source: palm pose -> IK -> joint targets within limits -> the arm follows."""

import numpy as np
import pytest

from studio.control.loop import ControlLoop
from studio.sim.types import ImpedanceMode
from studio.sim.world import DEFAULT_BED_HEIGHT_CM, INITIAL_JOINT_ANGLES_RAD
from studio.teleop.exceptions import GizmoTargetError
from studio.teleop.gizmo import GizmoSource, matrix_to_wxyz, wxyz_to_matrix


@pytest.fixture()
def gizmo(headless_world):
    headless_world.reset()
    return GizmoSource(headless_world.model, INITIAL_JOINT_ANGLES_RAD)


def _rotation_angle_rad(r1: np.ndarray, r2: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(r1.T @ r2) - 1.0) / 2.0, -1.0, 1.0)))


def test_quaternion_helpers_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        back = matrix_to_wxyz(wxyz_to_matrix(q))
        assert min(np.linalg.norm(back - q), np.linalg.norm(back + q)) < 1e-9
        assert back[0] >= 0.0


@pytest.mark.parametrize("side", ["left", "right"])
def test_a_moved_palm_target_is_reached_by_the_ik_solution(gizmo, side):
    pos0, wxyz0 = gizmo.palm_pose(side)
    target = pos0 + np.array([0.06, 0.05, -0.08])
    result = gizmo.set_palm_target(side, target, wxyz0)
    assert result.converged
    pos, wxyz = gizmo.palm_pose(side)
    assert np.linalg.norm(pos - target) < 2e-3
    assert _rotation_angle_rad(wxyz_to_matrix(wxyz), wxyz_to_matrix(wxyz0)) < 0.03


def test_moving_one_hand_leaves_the_other_arm_alone(gizmo):
    before = gizmo.joint_targets_rad
    pos, wxyz = gizmo.palm_pose("left")
    gizmo.set_palm_target("left", pos + [0.0, 0.08, 0.0], wxyz)
    after = gizmo.joint_targets_rad
    assert not np.allclose(after[:7], before[:7])
    np.testing.assert_array_equal(after[7:], before[7:])


def test_an_unreachable_target_gives_joints_within_limits(gizmo, headless_world):
    pos, wxyz = gizmo.palm_pose("right")
    result = gizmo.set_palm_target("right", pos + [0.0, 3.0, 0.0], wxyz)  # 3 m away
    assert not result.converged
    q = gizmo.joint_targets_rad
    lo, hi = headless_world.joint_limits_rad[:, 0], headless_world.joint_limits_rad[:, 1]
    assert np.all(np.isfinite(q))
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)


@pytest.mark.parametrize("side, position, wxyz, expected", [
    ("left", [np.nan, 0.0, 1.0], [1, 0, 0, 0], "finite"),
    ("left", [0.0, np.inf, 1.0], [1, 0, 0, 0], "finite"),
    ("left", [0.0, 0.0], [1, 0, 0, 0], "3 finite"),
    ("right", [0.0, 0.3, 1.0], [0, 0, 0, 0], "non-zero quaternion"),
    ("right", [0.0, 0.3, 1.0], [1, np.nan, 0, 0], "non-zero quaternion"),
    ("middle", [0.0, 0.3, 1.0], [1, 0, 0, 0], "side must be"),
])
def test_bad_targets_are_refused_and_the_targets_hold(gizmo, side, position, wxyz, expected):
    before = gizmo.joint_targets_rad
    with pytest.raises(GizmoTargetError, match=expected):
        gizmo.set_palm_target(side, np.asarray(position, dtype=float), np.asarray(wxyz, dtype=float))
    np.testing.assert_array_equal(gizmo.joint_targets_rad, before)


def test_commands_carry_the_operators_mode_and_each_target_is_recorded_once(gizmo, headless_world):
    obs = headless_world.observe()
    assert gizmo.command(obs).impedance_mode == ImpedanceMode.SOFT
    gizmo.mode = ImpedanceMode.HARD
    assert gizmo.command(obs).impedance_mode == ImpedanceMode.HARD
    assert gizmo.take_input() is None
    pos, wxyz = gizmo.palm_pose("left")
    gizmo.set_palm_target("left", pos, wxyz)
    first = gizmo.take_input()
    assert first["type"] == "gizmo" and first["side"] == "left"
    assert gizmo.take_input() is None


def test_the_simulated_palm_follows_a_dragged_gizmo(headless_world):
    world = headless_world
    obs = world.reset(bed_height_cm=DEFAULT_BED_HEIGHT_CM)  # the shared world keeps the last test's bed
    gizmo = GizmoSource(world.model, INITIAL_JOINT_ANGLES_RAD)
    loop = ControlLoop(world, obs)
    pos0, wxyz0 = gizmo.palm_pose("left")
    target = pos0 + np.array([0.05, 0.06, -0.06])
    gizmo.set_palm_target("left", target, wxyz0)
    for _ in range(200):  # 2 s of 10 ms slices through the impedance controller
        loop.tick(gizmo)
    palm = world.truth().left_palm_pos_m
    assert np.linalg.norm(palm - target) < 0.015
    # the untouched right hand stayed where it was
    assert np.linalg.norm(world.truth().right_palm_pos_m - gizmo.palm_pose("right")[0]) < 0.015
