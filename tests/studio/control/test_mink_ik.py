"""The gizmo's mink IK: its limits keep the hands out of the mattress and the other arm; the gizmo
never holds the control thread up while it solves."""

import threading

import numpy as np
import pytest

import mujoco

from studio.control.ik import ArmIK, IKResult
from studio.control.mink_ik import MinkArmIK
from studio.sim.world import INITIAL_JOINT_ANGLES_RAD
from studio.teleop.gizmo import GizmoSource

_HAND = ("palm", "fingers", "forearm_geom")


def _arm_slices(side):
    return (slice(0, 7), slice(7, 14)) if side == "left" else (slice(7, 14), slice(0, 7))


def _least_distance_m(world, side, q_arm, others, q_other=None) -> float:
    """Least distance, in the world's own model, between a hand/forearm at ``q_arm`` and geoms ``others``."""
    m = world.model
    d = mujoco.MjData(m)
    d.qpos[:] = world.data.qpos
    own, other = _arm_slices(side)
    ik = ArmIK(m, side)
    d.qpos[ik._qadr] = q_arm
    if q_other is not None:
        d.qpos[ArmIK(m, "right" if side == "left" else "left")._qadr] = q_other
    mujoco.mj_kinematics(m, d)
    return min(mujoco.mj_geomDistance(m, d, m.geom(f"{side}_{g}").id, m.geom(o).id, 1.0, None)
               for g in _HAND for o in others)


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("bed_height_cm", [56.0, 65.0])
def test_a_palm_target_inside_the_mattress_stops_at_its_surface(headless_world, side, bed_height_cm):
    world = headless_world
    world.reset(bed_height_cm=bed_height_cm)
    own, other = _arm_slices(side)
    q0, q_other = INITIAL_JOINT_ANGLES_RAD[own], INITIAL_JOINT_ANGLES_RAD[other]
    dls, mink_ik = ArmIK(world.model, side), MinkArmIK(world.model, side)
    pos0, rot0 = dls.forward(q0)
    target = pos0.copy()
    target[2] = bed_height_cm / 100.0 - 0.10  # 10 cm into the mattress, straight below the palm
    through = dls.solve(target, rot0, q0, iterations=30)
    stopped = mink_ik.solve(target, rot0, q0, q_other=q_other, iterations=30)
    assert not stopped.converged
    # the hand-written solver goes through; mink's limit stops the hand within a few mm of the top
    assert _least_distance_m(world, side, through.joint_angles_rad, ["mattress"]) < -0.05
    gap = _least_distance_m(world, side, stopped.joint_angles_rad, ["mattress"], q_other)
    assert -0.001 <= gap <= 0.01, gap
    assert mink_ik.clearance_m() == pytest.approx(min(gap, mink_ik.clearance_m()), abs=1e-6)


def test_a_palm_target_on_the_other_hand_keeps_the_arms_apart(headless_world):
    world = headless_world
    world.reset(bed_height_cm=65.0)
    q_left, q_right = INITIAL_JOINT_ANGLES_RAD[:7], INITIAL_JOINT_ANGLES_RAD[7:]
    right_palm, _ = ArmIK(world.model, "right").forward(q_right)
    dls, mink_ik = ArmIK(world.model, "left"), MinkArmIK(world.model, "left")
    _, rot0 = dls.forward(q_left)
    right_geoms = [f"right_{g}" for g in ("upper_arm_geom", "forearm_geom", "palm", "fingers")]
    through = dls.solve(right_palm, rot0, q_left, iterations=60)
    apart = mink_ik.solve(right_palm, rot0, q_left, q_other=q_right, iterations=60)
    assert _least_distance_m(world, "left", through.joint_angles_rad, right_geoms, q_right) < 0.0
    assert _least_distance_m(world, "left", apart.joint_angles_rad, right_geoms, q_right) >= -0.001


def test_a_free_target_is_reached_as_the_hand_written_solver_reaches_it(headless_world):
    world = headless_world
    world.reset(bed_height_cm=65.0)
    q0 = INITIAL_JOINT_ANGLES_RAD[:7]
    mink_ik = MinkArmIK(world.model, "left")
    pos0, rot0 = mink_ik.forward(q0, INITIAL_JOINT_ANGLES_RAD[7:])
    target = pos0 + np.array([0.06, 0.05, -0.08])
    result = mink_ik.solve(target, rot0, q0, q_other=INITIAL_JOINT_ANGLES_RAD[7:], iterations=60)
    assert result.converged and result.position_error_m < 2e-3
    lo, hi = mink_ik.limits_rad[:, 0], mink_ik.limits_rad[:, 1]
    assert np.all(result.joint_angles_rad >= lo - 1e-9) and np.all(result.joint_angles_rad <= hi + 1e-9)


class _BlockedSolver:
    """Stands in for one arm's solver: a solve waits until released."""

    def __init__(self, real: MinkArmIK) -> None:
        self.real, self.started, self.release = real, threading.Event(), threading.Event()
        self.ended = threading.Event()

    def forward(self, *args, **kwargs):
        return self.real.forward(*args, **kwargs)

    def solve(self, target, rot, q_init, q_other=None, iterations=30):
        self.started.set()
        try:
            assert self.release.wait(10.0)
            return IKResult(np.asarray(q_init) + 0.01, 0.0, 0.0, True)
        finally:
            self.ended.set()


def _a_blocked_solve(world) -> tuple[GizmoSource, _BlockedSolver, threading.Thread]:
    """A gizmo whose left-arm solve has begun (in a thread, as viser's) and waits to be released."""
    gizmo = GizmoSource(world.model, INITIAL_JOINT_ANGLES_RAD)
    blocked = _BlockedSolver(gizmo._ik["left"])
    gizmo._ik["left"] = blocked
    pos, wxyz = gizmo.palm_pose("left")
    worker = threading.Thread(target=gizmo.set_palm_target, args=("left", pos, wxyz))
    worker.start()
    assert blocked.started.wait(10.0)
    return gizmo, blocked, worker


def test_the_control_thread_reads_the_targets_while_a_solve_runs(headless_world):
    gizmo, blocked, worker = _a_blocked_solve(headless_world)
    observation = headless_world.reset()
    np.testing.assert_array_equal(gizmo.command(observation).joint_targets_rad, INITIAL_JOINT_ANGLES_RAD)
    blocked.release.set()
    worker.join(10.0)
    np.testing.assert_allclose(gizmo.joint_targets_rad[:7], INITIAL_JOINT_ANGLES_RAD[:7] + 0.01)


def test_a_hold_during_a_solve_wins_over_its_result(headless_world):
    gizmo, blocked, worker = _a_blocked_solve(headless_world)
    held = INITIAL_JOINT_ANGLES_RAD - 0.02
    gizmo.hold(held)  # a reset or a hand-over while the solve ran
    blocked.release.set()
    worker.join(10.0)
    np.testing.assert_array_equal(gizmo.joint_targets_rad, held)


def test_the_palm_pose_is_read_while_a_solve_runs(headless_world):
    gizmo, blocked, worker = _a_blocked_solve(headless_world)
    try:
        pos, _ = gizmo.palm_pose("left")  # the 3D view's question: answered, not queued behind the solve
        assert not blocked.ended.is_set()
        assert np.all(np.isfinite(pos))
    finally:
        blocked.release.set()
        worker.join(10.0)
