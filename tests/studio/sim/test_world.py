"""The simulated world: bed, mannequin physics and the stepping API."""

import numpy as np
import pytest

import studio  # noqa: F401
import mujoco

from studio.sim import Command, ImpedanceMode
from studio.sim.exceptions import InvalidCommand, InvalidSetting
from studio.sim.world import CONTROL_PERIOD_S, INITIAL_JOINT_ANGLES_RAD

KNEE_STEADY_N = 20.0  # what the right hand presses on the knees during the task


def _force_to_raise_upper_back(world, pitch_deg: float, ramp_n_per_s: float = 20.0, max_n: float = 150.0):
    """Ramp an upward force under the upper back (shoulder blades) with the knees steadied;
    return the force at which the torso pitch first exceeds ``pitch_deg``."""
    m, d = world.model, world.data
    world.reset()
    torso = m.body("mannequin_torso").id
    shins = [m.body("mannequin_shin_l").id, m.body("mannequin_shin_r").id]
    under_back_local = np.array([-0.40, 0.0, -0.095])
    force = 0.0
    while force < max_n:
        for _ in range(25):
            force += ramp_n_per_s * m.opt.timestep
            d.qfrc_applied[:] = 0.0
            point = d.xpos[torso] + d.xmat[torso].reshape(3, 3) @ under_back_local
            mujoco.mj_applyFT(m, d, np.array([0, 0, force]), np.zeros(3), point, torso, d.qfrc_applied)
            for shin in shins:
                mujoco.mj_applyFT(m, d, np.array([0, 0, -KNEE_STEADY_N / 2]), np.zeros(3), d.xpos[shin].copy(),
                                  shin, d.qfrc_applied)
            mujoco.mj_step(m, d)
        if np.degrees(world.truth().torso_pitch_rad) > pitch_deg:
            d.qfrc_applied[:] = 0.0
            return force
    d.qfrc_applied[:] = 0.0
    return None


def test_upper_body_rises_only_past_about_72_newtons(headless_world):
    force = _force_to_raise_upper_back(headless_world, pitch_deg=15.0)
    assert force is not None, "the upper body never rose under a 150 N ramp"
    assert 72 * 0.75 <= force <= 72 * 1.25, f"upper body rose at {force:.1f} N, expected 72 N ± 25%"


def test_small_push_on_head_shifts_the_mannequin(headless_world):
    w = headless_world
    m, d = w.model, w.data
    w.reset()
    head = m.body("mannequin_head").id
    before = d.xpos[head].copy()
    for _ in range(int(1.0 / m.opt.timestep)):  # 1 N sideways for 1 s
        d.qfrc_applied[:] = 0.0
        mujoco.mj_applyFT(m, d, np.array([0.0, 1.0, 0.0]), np.zeros(3), d.xpos[head].copy(), head, d.qfrc_applied)
        mujoco.mj_step(m, d)
    d.qfrc_applied[:] = 0.0
    moved_mm = 1000 * np.linalg.norm(d.xpos[head] - before)
    assert moved_mm > 5.0, f"1 N on the head for 1 s moved it only {moved_mm:.2f} mm"


def test_mannequin_is_free_not_welded(headless_world):
    m = headless_world.model
    root = m.joint("mannequin_root")
    assert m.jnt_type[root.id] == mujoco.mjtJoint.mjJNT_FREE
    assert m.body_weldid[m.body("mannequin_pelvis").id] != 0


def test_mannequin_matches_the_papers_size_and_mass(headless_world):
    m = headless_world.model
    pelvis = m.body("mannequin_pelvis").id
    assert m.body_subtreemass[pelvis] == pytest.approx(8.0, abs=0.05)
    for joint in ("mannequin_hip", "mannequin_knee_l", "mannequin_knee_r", "mannequin_neck_joint"):
        assert m.joint(joint).id >= 0


@pytest.mark.parametrize("height_cm", [54.0, 65.0, 73.0])
def test_bed_height_is_settable_and_mannequin_lies_on_it(headless_world, height_cm):
    w = headless_world
    w.reset(bed_height_cm=height_cm)
    for _ in range(10):
        w.step(w.hold())
    truth = w.truth()
    assert truth.bed_height_m == pytest.approx(height_cm / 100)
    mattress_top = w.data.xpos[w.model.body("bed").id][2]
    assert mattress_top == pytest.approx(height_cm / 100)
    # the neck rests just above the mattress, whatever the height
    assert 0.05 < truth.neck_pos_m[2] - mattress_top < 0.14
    assert truth.torso_pitch_rad == pytest.approx(0.0, abs=np.deg2rad(3))


def test_bed_height_out_of_range_is_refused(headless_world):
    with pytest.raises(InvalidSetting, match="54-73 cm"):
        headless_world.reset(bed_height_cm=80.0)
    with pytest.raises(InvalidSetting):
        headless_world.reset(bed_height_cm=float("nan"))


def test_bed_is_205_by_95_cm_with_a_handrail_on_the_robots_left(headless_world):
    m = headless_world.model
    half = m.geom_size[m.geom("mattress").id]
    assert 2 * half[0] == pytest.approx(2.05) and 2 * half[1] == pytest.approx(0.95)
    w = headless_world
    w.reset()
    rail_x = w.data.geom_xpos[m.geom("rail_bar").id][0]
    robot_x = w.data.xpos[m.body("robot_torso").id][0]
    assert rail_x < robot_x  # robot faces +y, so its left is -x


def test_step_is_one_control_period_of_physics(headless_world):
    w = headless_world
    obs0 = w.reset()
    assert w.model.opt.timestep <= 0.002
    obs1 = w.step(w.hold())
    assert obs1.time_s - obs0.time_s == pytest.approx(CONTROL_PERIOD_S, abs=1e-9)
    assert obs1.step == obs0.step + 1


def test_command_outside_joint_limits_is_clipped_and_bad_commands_refused(headless_world):
    w = headless_world
    w.reset()
    with pytest.raises(ValueError):
        Command(joint_targets_rad=(0.0,) * 13)
    with pytest.raises(ValueError):
        Command(joint_targets_rad=(float("inf"),) + (0.0,) * 13)
    with pytest.raises(InvalidCommand):
        w.step("not a command")
    wild = Command(joint_targets_rad=(10.0,) * 14, impedance_mode=ImpedanceMode.SOFT, source="test")
    for _ in range(80):
        obs = w.step(wild)
    assert np.all(obs.commanded_angles_rad <= w.joint_limits_rad[:, 1] + 1e-9)


def test_commanded_angle_changes_are_rate_limited(headless_world):
    from studio.sim.impedance import MAX_COMMAND_RATE_RAD_S

    w = headless_world
    w.reset()
    target = INITIAL_JOINT_ANGLES_RAD.copy()
    target[0] += 1.0
    obs = w.step(Command.from_array(target, ImpedanceMode.SOFT, "test"))
    moved = obs.commanded_angles_rad[0] - INITIAL_JOINT_ANGLES_RAD[0]
    assert moved == pytest.approx(MAX_COMMAND_RATE_RAD_S * CONTROL_PERIOD_S, rel=1e-6)


def test_mannequin_poses_are_copies_of_the_state_after_the_step_and_leave_the_world_alone(headless_world):
    import copy

    from studio.sim.mannequin import neck_centre_m, quat_to_mat, torso_pitch_rad

    w = headless_world
    w.reset(bed_height_cm=60.0)
    for _ in range(5):
        w.step(w.hold())
    truth_before = w.truth()
    poses = w.mannequin_poses()
    assert poses.bodies[:4] == ("mannequin_pelvis", "mannequin_torso", "mannequin_neck", "mannequin_head")
    assert poses.positions_m.shape == (8, 3) and poses.wxyz.shape == (8, 4)
    live = copy.copy(w.data)
    mujoco.mj_forward(w.model, live)  # the poses of the state the observation reports
    ids = [w.model.body(b).id for b in poses.bodies]
    np.testing.assert_allclose(poses.positions_m, live.xpos[ids], rtol=0, atol=1e-12)
    np.testing.assert_allclose(poses.wxyz, live.xquat[ids], rtol=0, atol=1e-12)
    # the shared formulas give truth()'s neck centre and pitch from the same state
    neck, torso = poses.bodies.index("mannequin_neck"), poses.bodies.index("mannequin_torso")
    np.testing.assert_allclose(neck_centre_m(poses.positions_m[neck], quat_to_mat(poses.wxyz[neck])),
                               neck_centre_m(live.xpos[ids[neck]], live.xmat[ids[neck]]), rtol=0, atol=1e-12)
    pitch_rad = float(torso_pitch_rad(quat_to_mat(poses.wxyz[torso])))
    assert abs(pitch_rad - float(torso_pitch_rad(live.xmat[ids[torso]]))) < 1e-12
    # reading them changes nothing the world reports, and what was handed out is a copy
    assert np.array_equal(w.truth().neck_pos_m, truth_before.neck_pos_m)
    poses.positions_m[:] = 0.0
    assert np.all(w.mannequin_poses().positions_m[:, 2] > 0.5)
