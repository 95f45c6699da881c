"""The scripted demonstrator does the task through the normal command path."""

import numpy as np
import pytest

from studio.evaluation.runner import PolicySpec, run_trial
from studio.sim import ImpedanceMode
from studio.teleop.scripted import EPISODE_STEPS, ScriptedDemonstrator


@pytest.mark.parametrize("height_cm,known", [(65.0, True), (62.0, False)])
def test_one_demonstration_succeeds_at_a_known_and_an_unknown_height(headless_world, height_cm, known):
    result = run_trial(PolicySpec(kind="scripted"), height_cm, trial=0, seed=3, world=headless_world)
    assert result.verdict.reaching_success, result.verdict.reasons
    assert result.verdict.lifting_success, result.verdict.reasons
    assert result.verdict.max_torso_pitch_deg >= 20.0


def test_demonstrator_reaches_soft_then_lifts_hard(headless_world):
    w = headless_world
    obs = w.reset(bed_height_cm=59.0)
    demo = ScriptedDemonstrator(w, seed=1)
    demo.reset(obs)
    modes, phases = [], []
    for _ in range(EPISODE_STEPS):
        cmd = demo.command(obs)
        obs = w.step(cmd)
        modes.append(cmd.impedance_mode)
        phases.append(demo.phase)
    first_hard = modes.index(ImpedanceMode.HARD)
    assert all(m is ImpedanceMode.SOFT for m in modes[:first_hard])
    assert all(m is ImpedanceMode.HARD for m in modes[first_hard:])
    assert phases.index("lift") >= first_hard
    assert demo.done(obs)


def test_seeds_vary_timing_and_path(headless_world):
    w = headless_world
    trajectories = []
    for seed in (0, 1):
        obs = w.reset(bed_height_cm=65.0)
        demo = ScriptedDemonstrator(w, seed=seed)
        demo.reset(obs)
        trajectories.append(np.array([demo.command(w.step(w.hold())).as_array() for _ in range(120)]))
    assert np.max(np.abs(trajectories[0] - trajectories[1])) > 0.02


def test_demonstrator_follows_a_displaced_mannequin(headless_world):
    from studio.sim.world import MannequinPlacement

    w = headless_world
    obs = w.reset(bed_height_cm=68.0, placement=MannequinPlacement(dx_m=0.03, dy_m=-0.03, dyaw_rad=0.04))
    demo = ScriptedDemonstrator(w, seed=2)
    demo.reset(obs)
    from studio.evaluation.success import Trajectory, judge

    traj = Trajectory()
    for _ in range(EPISODE_STEPS):
        obs = w.step(demo.command(obs))
        traj.append(obs, w.truth())
    verdict = judge(traj)
    assert verdict.reaching_success and verdict.lifting_success, verdict.reasons
