"""Sensing: joint torque readings, eye images, contacts by body."""

import numpy as np
import pytest

import studio  # noqa: F401
import mujoco

from studio.control.ik import ArmIK
from studio.sim import Command, ImpedanceMode
from studio.teleop.scripted import PALM_DOWN


def _press_left_palm_on_mattress(world, depth_m: float, steps: int = 60):
    w = world
    w.reset()
    ik = ArmIK(w.model, "left")
    bed_z = w.truth().bed_height_m
    q = w.joint_targets_rad
    # above the near bed edge, beside the mannequin's arm, palm down
    target = np.array([-0.62, 0.04, bed_z + 0.011 - depth_m])
    # approach from above first so the path stays clear of the mannequin
    for z in (bed_z + 0.25, target[2]):
        res = ik.solve(np.array([target[0], target[1], z]), PALM_DOWN, q[:7], iterations=300)
        q = np.concatenate([res.joint_angles_rad, q[7:]])
        for _ in range(steps):
            obs = w.step(Command.from_array(q, ImpedanceMode.HARD, "test"))
    return obs


def test_torque_reads_zero_in_free_motion_and_rises_in_contact(headless_world):
    w = headless_world
    w.reset()
    q = w.joint_targets_rad
    q[[0, 7]] += 0.3
    q[[3, 10]] -= 0.3
    for _ in range(20):  # moving through free air, away from the joint limits
        obs = w.step(Command.from_array(q, ImpedanceMode.HARD, "test"))
        assert np.max(np.abs(obs.joint_torques_nm)) < 0.05
    obs = _press_left_palm_on_mattress(w, depth_m=0.02)
    assert obs.touches("left_hand", "bed")
    assert np.max(np.abs(obs.joint_torques_nm[:7])) > 1.0


def test_torque_reading_matches_contact_forces_through_the_jacobian(headless_world):
    """Cross-check: the sensor equals J^T f of the hand's contacts, seen from the other side."""
    w = headless_world
    _press_left_palm_on_mattress(w, depth_m=0.02)
    m, d = w.model, w.data
    tau = -d.qfrc_constraint[w._arm_dof[:7]]
    hand_geoms = {m.geom("left_palm").id, m.geom("left_fingers").id}
    tau_from_contacts = np.zeros(m.nv)
    jacp = np.zeros((3, m.nv))
    for i in range(d.ncon):
        c = d.contact[i]
        if c.geom1 in hand_geoms or c.geom2 in hand_geoms:
            f6 = np.zeros(6)
            mujoco.mj_contactForce(m, d, i, f6)
            f_world = c.frame.reshape(3, 3).T @ f6[:3]  # force on geom2 from geom1
            hand_is_geom2 = c.geom2 in hand_geoms
            f_on_hand = f_world if hand_is_geom2 else -f_world
            body = m.geom_bodyid[c.geom2 if hand_is_geom2 else c.geom1]
            mujoco.mj_jac(m, d, jacp, None, c.pos, body)
            tau_from_contacts += jacp.T @ f_on_hand
    # a joint resting on its limit is an external load too: add the limit constraint rows
    efc_j = d.efc_J.reshape(d.nefc, m.nv) if d.nefc else np.zeros((0, m.nv))
    for i in range(d.nefc):
        if d.efc_type[i] == mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT:
            tau_from_contacts += efc_j[i] * d.efc_force[i]
    expected = -tau_from_contacts[w._arm_dof[:7]]
    assert np.linalg.norm(expected) > 0.5
    np.testing.assert_allclose(tau, expected, atol=0.05 * np.linalg.norm(expected) + 0.02)


def test_pressing_harder_reads_more_torque(headless_world):
    light = _press_left_palm_on_mattress(headless_world, depth_m=0.005)
    firm = _press_left_palm_on_mattress(headless_world, depth_m=0.03)
    assert np.linalg.norm(firm.joint_torques_nm[:7]) > 1.5 * np.linalg.norm(light.joint_torques_nm[:7])


def test_eye_images_are_64x64_rgb_and_see_the_scene(camera_world):
    obs = camera_world.reset()
    for img in (obs.left_image, obs.right_image):
        assert img.shape == (64, 64, 3) and img.dtype == np.uint8
        assert img.std() > 10  # not a blank frame
    # two eyes, two viewpoints
    assert np.mean(np.abs(obs.left_image.astype(int) - obs.right_image.astype(int))) > 1.0


def test_rendering_is_configured_for_fast_cpu_frames(camera_world):
    m = camera_world.model
    assert m.vis.quality.shadowsize == 0 and m.vis.quality.offsamples == 0
    assert m.vis.global_.offwidth <= 128


def test_contacts_name_robot_part_and_mannequin_part(headless_world):
    obs = _press_left_palm_on_mattress(headless_world, depth_m=0.02)
    parts = {(c.robot_part, c.other_part) for c in obs.contacts}
    assert ("left_hand", "bed") in parts
    assert all(c.force_n >= 0 for c in obs.contacts)


def test_hand_on_the_head_is_reported_as_head_contact(headless_world):
    from bad_sources import HeadHitter

    w = headless_world
    obs = w.reset()
    source = HeadHitter(w)
    source.reset(obs)
    seen = set()
    for _ in range(80):
        obs = w.step(source.command(obs))
        seen |= {(c.robot_part, c.other_part) for c in obs.contacts}
    assert ("left_hand", "head") in seen
