"""Impedance control: calibrated compliance, gravity compensation, mode switches, saturation."""

import numpy as np
import pytest

from studio.control.calibration import hand_deflection_m, reference_pose
from studio.sim.impedance import compensation_rad_per_nm, joint_gains
from studio.sim import Command, ImpedanceMode


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("mode,force_n", [(ImpedanceMode.SOFT, 3.0), (ImpedanceMode.HARD, 8.0)])
def test_hand_moves_1_cm_under_3_n_soft_and_8_n_hard(headless_world, side, mode, force_n):
    cm = 100 * hand_deflection_m(headless_world, side, mode, force_n)
    assert cm == pytest.approx(1.0, rel=0.25), f"{mode.value} {side} hand moved {cm:.2f} cm under {force_n:g} N"


def test_gravity_is_compensated_so_a_held_pose_does_not_sag(headless_world):
    w = headless_world
    w.reset(bed_height_cm=65.0)  # the reference pose is above the mannequin at this height
    q = reference_pose(w)
    cmd = Command.from_array(q, ImpedanceMode.SOFT, "test")
    for _ in range(120):
        obs = w.step(cmd)
    # soft gains are low: without gravity compensation the arms would sag by tenths of a radian
    assert np.max(np.abs(obs.joint_angles_rad - q)) < 0.01


def test_switching_mode_mid_motion_causes_no_jump_beyond_the_gains(headless_world):
    w = headless_world
    w.reset(bed_height_cm=65.0)  # the reference pose is above the mannequin at this height
    q = reference_pose(w)
    soft = Command.from_array(q, ImpedanceMode.SOFT, "test")
    for _ in range(60):
        w.step(soft)
    moving = q.copy()
    moving[[0, 3, 7, 10]] += 0.3
    for _ in range(3):  # mid-motion
        w.step(Command.from_array(moving, ImpedanceMode.SOFT, "test"))
    d = w.data
    q_now = w.observe(render=False).joint_angles_rad
    target = w.joint_targets_rad
    k_soft, _ = joint_gains(ImpedanceMode.SOFT)
    k_hard, _ = joint_gains(ImpedanceMode.HARD)
    velocity_before = d.qvel[w._arm_dof].copy()
    obs = w.step(Command.from_array(moving, ImpedanceMode.HARD, "test"))
    assert obs.impedance_mode is ImpedanceMode.HARD
    # the torque change the switch implies is (K_hard - K_soft)(q_cmd - q); the velocity change
    # over one step must stay within what that torque (plus tracking) can produce — no spikes
    implied_nm = np.abs((k_hard - k_soft) * (target - q_now))
    assert np.all(implied_nm < 60.0)
    dv = np.abs(obs.joint_velocities_rad_s - velocity_before)
    assert np.max(dv) < 3.0, f"velocity jumped by {np.max(dv):.2f} rad/s at the switch"


def test_torque_saturates_at_the_actuator_limits(headless_world):
    w = headless_world
    w.reset()
    m, d = w.model, w.data
    cmd = w.joint_targets_rad.copy()
    cmd[0] = w.joint_limits_rad[0, 1]  # far target: the impedance law asks for more than the motor has
    w.step(Command.from_array(cmd, ImpedanceMode.HARD, "test"))
    limit = m.actuator_forcerange[0, 1]
    assert np.all(np.abs(d.actuator_force[:14]) <= m.actuator_forcerange[:14, 1] + 1e-9)
    assert limit > 0


def test_compensation_constant_is_the_inverse_hard_stiffness():
    k_hard, _ = joint_gains(ImpedanceMode.HARD)
    for j in (1, 4, 6):
        assert compensation_rad_per_nm(j) == pytest.approx(1.0 / k_hard[j - 1])
