"""The scripted demonstrator does the task through the normal command path."""

import numpy as np
import pytest

from studio.evaluation.runner import PolicySpec, drive, run_trial
from studio.evaluation.success import judge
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
    verdict = judge(drive(w, ScriptedDemonstrator(w, seed=2), obs, EPISODE_STEPS))
    assert verdict.reaching_success and verdict.lifting_success, verdict.reasons


@pytest.mark.parametrize("height_cm", [56.0, 71.0])
def test_demonstrator_does_the_task_with_the_mannequin_at_the_widest_placement_dagger_allows(headless_world,
                                                                                              height_cm):
    """`studio dagger --placement-cm` may lay the mannequin up to MAX_PLACEMENT_XY_M off along and
    across the bed; the demonstrator relabels those scenes, so it must do the task at each corner."""
    from studio.sim.world import MAX_PLACEMENT_XY_M, MannequinPlacement

    w = headless_world
    for k, (sx, sy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
        placement = MannequinPlacement(dx_m=sx * MAX_PLACEMENT_XY_M, dy_m=sy * MAX_PLACEMENT_XY_M,
                                       dyaw_rad=float(np.deg2rad(3.0)) * sx * sy)
        obs = w.reset(bed_height_cm=height_cm, placement=placement)
        verdict = judge(drive(w, ScriptedDemonstrator(w, seed=40 + k), obs, EPISODE_STEPS))
        assert verdict.reaching_success and verdict.lifting_success, (placement, verdict.reasons)


def test_left_hand_never_rests_between_the_start_and_the_gap(headless_world):
    """A learned policy stalls wherever the demonstrations pause: the planned palm keeps moving
    (≥ 3 cm/s) from the first half second until it is within the last few centimetres of the gap,
    and never bursts (≤ 0.35 m/s)."""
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
    assert (~far[10:]).any(), "the planned palm never gets near the gap"
    arrive = int(np.argmax(~far[10:])) + 10  # first step near the gap
    assert arrive * CONTROL_PERIOD_S < demo.plan.t_lift_start
    assert speed[10:arrive].min() > 0.03, f"the palm nearly stops at step {10 + int(np.argmin(speed[10:arrive]))}"
    assert speed[10:arrive].max() < 0.35  # no bursts either


def test_path_timing_starts_and_ends_at_rest_and_slows_where_asked():
    from studio.teleop.scripted import _PathTiming

    line = lambda u: np.array([u, 0.0, 0.0])  # noqa: E731 — 1 m straight, any parametrisation
    slow = _PathTiming(line, 1.0, 4.0, 0.1, 0.1, slow_from_u=0.6, slow_before_m=0.1, slow_fraction=0.5)

    def speed(t: float) -> float:
        return (slow.distance(t + 0.01) - slow.distance(t - 0.01)) / 0.02

    assert slow.distance(3.9) < 0.999 and speed(0.02) < 0.2 * speed(1.0) and speed(3.98) < 0.2 * speed(3.0)
    # the slow-down begins slow_before_m ahead of path(slow_from_u), blends over 3 cm, then halves the speed
    t_at = lambda s: float(np.interp(s, slow._s, slow._tau))  # noqa: E731
    cruise = 0.1 / (t_at(0.45) - t_at(0.35))
    slowed = 0.1 / (t_at(0.7) - t_at(0.6))
    assert slowed == pytest.approx(0.5 * cruise, rel=0.03)
    assert 0.1 / (t_at(0.5) - t_at(0.4)) == pytest.approx(cruise, rel=0.03)  # not yet slowed before 0.5 m
    with pytest.raises(ValueError, match="length"):
        _PathTiming(lambda u: np.zeros(3), 1.0, 1.0, 0.1, 0.1)


def test_the_left_hand_keeps_clear_of_the_back_and_head_on_its_way_under_the_neck(headless_world):
    """The demonstrations are what a policy imitates to about a centimetre: the left palm and
    fingers pass the upper back (torso) and the head with ≥ 1.5 cm to spare from the start of the
    descent to the lift, and keep ≥ 2 cm from the head through the lift (1.7 cm with the slide
    ending at the descent's offset, where policies touched the head as the lift began), at the
    lowest, a known and the highest bed, mannequin displaced (three seeds;
    `python -m research.demonstrator_clearance` gives the margins over 20 trials)."""
    import mujoco

    from studio.sim.world import MannequinPlacement

    w = headless_world
    m, d = w.model, w.data
    hand = [m.geom(n).id for n in ("left_palm", "left_fingers")]
    for height_cm, seed in ((56.0, 11), (65.0, 12), (71.0, 13)):
        obs = w.reset(bed_height_cm=height_cm, placement=MannequinPlacement.sample(seed))
        demo = ScriptedDemonstrator(w, seed=seed)
        demo.reset(obs)
        closest = {"torso": 1.0, "head": 1.0, "head in the lift": 1.0}
        for step in range(int(demo.plan.t_lift_end / 0.05)):
            obs = w.step(demo.command(obs))
            lifting = step * 0.05 >= demo.plan.t_lift_start
            # the descent beside the neck and the slide under it; then the lift (the hand lifts
            # the upper back, so only the head counts there)
            for key in (("head in the lift",) if lifting else ("torso", "head") if step >= 40 else ()):
                other = m.geom(key.split()[0]).id
                gap = min(mujoco.mj_geomDistance(m, d, g, other, 0.2, None) for g in hand)
                closest[key] = min(closest[key], gap)
        assert min(closest["torso"], closest["head"]) >= 0.015, (height_cm, closest)
        assert closest["head in the lift"] >= 0.02, (height_cm, closest)


def test_on_the_way_down_the_left_hand_passes_the_upper_back_with_3_cm_to_spare(headless_world):
    """Policies that failed with the mannequin toward the bed's head end brushed the upper back
    on the way down (the palm 9-16 cm over the mattress, the wrist over 1 N·m): there the
    demonstrator now comes down 2.5 cm toward the head from the neck and rounds its corner 1 cm
    further toward the head than the slide starts, so the hand keeps ≥ 3 cm from the back (with
    the descent over the neck, as before: 2.0-3.6 cm over these five scenes) while the head
    stays 12 cm off."""
    import mujoco

    from studio.sim.world import MannequinPlacement

    w = headless_world
    m, d = w.model, w.data
    hand = [m.geom(n).id for n in ("left_palm", "left_fingers")]
    torso, head = m.geom("torso").id, m.geom("head").id
    for height_cm, seed in ((56.0, 11), (59.0, 14), (65.0, 12), (68.0, 15), (71.0, 13)):
        obs = w.reset(bed_height_cm=height_cm, placement=MannequinPlacement.sample(seed))
        demo = ScriptedDemonstrator(w, seed=seed)
        demo.reset(obs)
        closest = {"torso": 1.0, "head": 1.0}
        for step in range(int(demo.plan.t_lift_start / 0.05)):
            obs = w.step(demo.command(obs))
            if step > 20 and 100 * w.truth().left_palm_pos_m[2] - height_cm >= 8.0:  # on the way down
                for name, other in (("torso", torso), ("head", head)):
                    gap = min(mujoco.mj_geomDistance(m, d, g, other, 0.2, None) for g in hand)
                    closest[name] = min(closest[name], gap)
        assert closest["torso"] >= 0.03, (height_cm, closest)
        assert closest["head"] >= 0.10, (height_cm, closest)


@pytest.mark.parametrize("height_cm", [56.0, 59.0, 71.0])
def test_a_right_hand_aimed_3_cm_too_high_still_steadies_the_knee(headless_world, monkeypatch, height_cm):
    """Below the trained beds, policies stopped their right hand 0.2-1.7 cm above the knee
    (aiming ~3 cm high): the demonstrations press deep enough that such an error still touches
    it. The demonstrator is told the knee is 3.2 cm higher than it is; the touch must come
    before the lift (with the old 2.5 cm press it stops 0.7 cm above the knee)."""
    from dataclasses import replace

    w = headless_world
    obs = w.reset(bed_height_cm=height_cm)
    real = w.truth
    with monkeypatch.context() as patched:  # the demonstrator reads the truth once, in reset()
        patched.setattr(w, "truth", lambda: replace(real(), knee_near_pos_m=real().knee_near_pos_m + [0, 0, 0.032]))
        demo = ScriptedDemonstrator(w, seed=5)
        demo.reset(obs)
    touched = False
    for _ in range(int(demo.plan.t_lift_start / 0.05)):
        obs = w.step(demo.command(obs))
        touched |= obs.touches("right_hand", "knee")
    assert touched
