"""The success checker judges trajectories on the paper's criteria."""

import numpy as np
import pytest

from bad_sources import HeadHitter
from studio.evaluation.runner import drive
from studio.evaluation.success import Trajectory, judge
from studio.teleop.scripted import EPISODE_STEPS, ScriptedDemonstrator


def _run(world, source, steps=EPISODE_STEPS, bed_height_cm=65.0):
    return drive(world, source, world.reset(bed_height_cm=bed_height_cm), steps)


def test_hand_driven_into_the_head_fails_reaching_for_the_head_contact(headless_world):
    verdict = judge(_run(headless_world, HeadHitter(headless_world), steps=100))
    assert not verdict.reaching_success
    assert not verdict.lifting_success
    assert any("head" in r and "non-target" in r for r in verdict.reasons), verdict.reasons


def test_good_demonstration_passes_both_criteria(headless_world):
    verdict = judge(_run(headless_world, ScriptedDemonstrator(headless_world, seed=5)))
    assert verdict.reaching_success and verdict.lifting_success, verdict.reasons
    assert verdict.insertion_step < verdict.lift_onset_step
    assert verdict.max_reach_wrist_torque_nm < 1.0


def test_reaching_without_lifting_passes_reaching_only(headless_world):
    """Stop the demonstrator before it lifts: reaching succeeds, lifting does not."""
    w = headless_world
    demo = ScriptedDemonstrator(w, seed=5)
    traj = _run(w, demo, steps=int(demo.plan.t_lift_start / 0.05) + 2)
    verdict = judge(traj)
    assert not verdict.lifting_success
    assert any("rose" in r or "bore" in r for r in verdict.reasons)


def test_excess_wrist_torque_during_reaching_fails_reaching():
    traj = Trajectory(
        wrist_torque_nm=[0.0, 1.5, 0.0, 0.0] + [2.0] * 30,
        contacts=[set(), set(), {("right_hand", "knee")}, {("left_hand", "neck")}] + [{("left_hand", "neck")}] * 30,
        left_palm_m=[np.array([0.0, -0.3, 1.0])] * 3 + [np.array([0.0, 0.0, 0.6])] * 31,
        neck_m=[np.array([0.0, 0.0, 0.7])] * 34,
        torso_pitch_rad=[0.0] * 10 + [np.deg2rad(30.0)] * 24,
        left_hand_height_m=[0.6] * 34,
    )
    verdict = judge(traj)
    assert not verdict.reaching_success
    assert any("during reaching" in r for r in verdict.reasons)


def test_empty_trajectory_is_refused():
    with pytest.raises(ValueError):
        judge(Trajectory())
