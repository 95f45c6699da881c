"""The live policy run (AutonomousRun) with stand-in sources: one policy step per observation across the
loop's slices, a step slower than the budget holds the last command and is counted, a takeover starts
from the targets in force and the policy keeps stepping for the hand-back."""

from __future__ import annotations

import threading
import time

import numpy as np

from studio.control.source import CommandSource
from studio.evaluation.autonomy import STEP_BUDGET_S, AutonomousRun
from studio.evaluation.success import TrialVerdict
from studio.sim.types import Command, ImpedanceMode, Observation
from studio.teleop.gizmo import GizmoSource


class CountingPolicy(CommandSource):
    """Commands its own step count on every joint; ``delay_s`` per step (set ``gate`` to hold a step)."""

    name = "stand_in"

    def __init__(self) -> None:
        self.steps = 0
        self.delay_s = 0.0
        self.gate: threading.Event | None = None

    def command(self, observation: Observation) -> Command:
        if self.gate is not None:
            self.gate.wait(5.0)
        time.sleep(self.delay_s)
        self.steps += 1
        return Command.from_array(np.full(14, 0.01 * self.steps), ImpedanceMode.HARD, self.name)


def _observation(step: int) -> Observation:
    z = np.zeros(14)
    return Observation(step=step, time_s=0.05 * step, joint_angles_rad=z, joint_velocities_rad_s=z,
                       joint_torques_nm=z, commanded_angles_rad=z, impedance_mode=ImpedanceMode.HARD,
                       left_image=None, right_image=None)


def test_the_policy_steps_once_per_observation_however_many_slices_ask():
    policy = CountingPolicy()
    run = AutonomousRun(policy=policy)
    run.reset(_observation(0))
    for step in range(3):
        commands = {run.command(_observation(step)).joint_targets_rad for _ in range(5)}  # five 10 ms slices
        assert len(commands) == 1
    assert policy.steps == 3 and run.overruns == 0
    run.close()


def test_a_step_over_the_budget_holds_the_last_command_and_is_counted_then_applies():
    policy = CountingPolicy()
    run = AutonomousRun(policy=policy)
    run.reset(_observation(0))
    first = run.command(_observation(0)).joint_targets_rad
    policy.gate = threading.Event()  # the next step blocks until released
    started = time.perf_counter()
    held = run.command(_observation(1)).joint_targets_rad
    assert time.perf_counter() - started < STEP_BUDGET_S + 0.05  # the slice waited at most the budget
    assert held == first and run.overruns == 1
    policy.gate.set()
    time.sleep(0.05)
    applied = run.command(_observation(1)).joint_targets_rad  # a later slice of the same step
    assert applied != first and applied[0] == 0.02
    run.close()


def test_a_takeover_starts_from_the_targets_in_force_and_the_policy_keeps_stepping(headless_world):
    observation = headless_world.reset()
    policy = CountingPolicy()
    run = AutonomousRun(policy=policy)
    run.reset(observation)
    run.command(observation)
    held = headless_world.joint_targets_rad.copy()
    gizmo = GizmoSource(headless_world.model, held)
    run.take_over(observation, held, ImpedanceMode.HARD, gizmo, "gizmo")
    assert run.driver == "operator" and run.takeovers[0].start_step == 0
    later = Observation(**{**observation.__dict__, "step": observation.step + 1})
    command = run.command(later)
    assert command.source == "gizmo" and np.allclose(command.as_array(), held, atol=1e-9)
    assert policy.steps == 2  # it kept stepping on what it observed
    assert run.takeovers[0].applied_after_s is not None
    run.hand_back()
    assert run.driver == "policy" and run.command(later).source == "stand_in"
    run.close()


def test_the_published_inference_percentiles_follow_the_run_and_cover_every_step_once_it_is_judged():
    run = AutonomousRun(policy=CountingPolicy(), steps=45)
    run.reset(_observation(0))
    run.infer_s.extend([0.001] * 30)
    early = run.telemetry()
    assert early["infer_ms_p99"] == 1.0 and early["compute_ms_p99"] is None  # an in-process policy: no compute
    run.infer_s.extend([0.005] * 10)
    assert run.telemetry()["infer_ms_p99"] == 1.0  # recomputed every 20 steps, not at each one
    run.infer_s.extend([0.005] * 10)
    assert run.telemetry()["infer_ms_p99"] == 5.0
    run.infer_s.append(0.009)
    run.verdict = TrialVerdict(reaching_success=False, lifting_success=False, insertion_step=None,
                               lift_onset_step=None, max_reach_wrist_torque_nm=0.0, max_torso_pitch_deg=0.0, reasons=[])
    assert run.telemetry()["infer_ms_p99"] > 5.0  # judged: every step counts
    run.close()


def test_the_step_annotations_carry_sknet_a_per_channel():
    """What is recorded with each step (/policy/telemetry) and shown live holds a per branch channel."""
    from policy.infer import PolicyStep

    policy = CountingPolicy()
    points = np.zeros((5, 2))
    channels = {"angle": [0.25, 0.75], "torque": [0.125, 0.5]}
    policy.last_step = PolicyStep(joint_targets_rad=np.zeros(14), predicted_torques_nm=np.zeros(14),
                                  points_current_px=points, points_predicted_px=points, points_right_px=points,
                                  sk_a={"angle": 0.5, "torque": 0.3125}, sk_b={"angle": 0.5, "torque": 0.6875},
                                  sk_a_channels=channels)
    run = AutonomousRun(policy=policy)
    run.reset(_observation(0))
    assert run.step_annotations()["sk_a_channels"] == channels
    assert run.telemetry()["sk_a_channels"] == channels
    run.close()
