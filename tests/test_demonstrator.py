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


def test_left_hand_never_rests_between_the_start_and_the_gap(headless_world):
    """A learned policy stalls wherever the demonstrations pause: the planned palm keeps moving
    (≥ 3 cm/s) from the first half second until it is within the last few centimetres of the gap,
    and its speed there is set by its place on the path, not by a clock."""
    from studio.control.ik import ArmIK
    from studio.teleop.scripted import CONTROL_PERIOD_S, RAMP_OUT_M

    w = headless_world
    obs = w.reset(bed_height_cm=62.0)
    demo = ScriptedDemonstrator(w, seed=4)
    demo.reset(obs)
    ik = ArmIK(w.model, "left")
    palm = np.array([ik.forward(q[:7])[0] for q in demo._trajectory])
    under = demo._waypoints["left_under"]
    speed = np.linalg.norm(np.diff(palm, axis=0), axis=1) / CONTROL_PERIOD_S
    far = np.linalg.norm(palm[1:] - under, axis=1) > RAMP_OUT_M + 0.02
    arrive = int(np.argmax(~far[10:])) + 10  # first step near the gap
    assert arrive * CONTROL_PERIOD_S < demo.plan.t_lift_start
    assert speed[10:arrive].min() > 0.03, f"the palm nearly stops at step {10 + int(np.argmin(speed[10:arrive]))}"
    assert speed[10:arrive].max() < 0.35  # no bursts either


def test_path_timing_arrives_on_time_with_position_set_speed():
    from studio.teleop.scripted import _PathTiming

    line = lambda u: np.array([u, 0.0, 0.0])  # noqa: E731 — 1 m straight, any parametrisation
    slow, fast = (_PathTiming(line, 1.0, d, 0.1, 0.1, slow_from_u=0.5, slow_fraction=0.5) for d in (4.0, 2.0))
    assert slow.distance(0.0) == pytest.approx(0.0, abs=1e-6)
    assert slow.distance(4.0) == pytest.approx(1.0, abs=1e-6) and fast.distance(2.0) == pytest.approx(1.0, abs=1e-6)
    # same shape, twice the speed: where the fast one is at t, the slow one is at 2t
    for t in (0.3, 0.9, 1.5):
        assert fast.distance(t) == pytest.approx(slow.distance(2 * t), abs=1e-3)
    # the second half (slowed to half the cruise) takes about twice as long as the cruise part
    t_half = np.interp(0.5, slow._s, slow._tau)
    t_3q = np.interp(0.75, slow._s, slow._tau)
    t_q = np.interp(0.25, slow._s, slow._tau)
    assert (t_3q - np.interp(0.55, slow._s, slow._tau)) / 0.2 == pytest.approx(2 * (t_half - t_q) / 0.25, rel=0.05)
