"""The scripted demonstrator standing in for the operator (studio.workflows.takeover): the rule takes
over when the palm leaves the reference corridor and hands back once it is back; the operator drives
the demonstrator's next step from the nearest reference state; the recording names each step's driver."""

from __future__ import annotations

import numpy as np
import pytest

from policy.data import POLICY_DRIVERS
from studio.control.source import CommandSource
from studio.episodes import EpisodeLibrary
from studio.sim.types import Command, ImpedanceMode, Observation
from studio.sim.world import MannequinPlacement, World, WorldConfig
from studio.teleop.scripted import ScriptedDemonstrator
from studio.workflows.takeover import (
    OPERATOR_SOURCE,
    Reference,
    TakeoverRule,
    record_takeover_rollout,
)

STEPS = 60
DRIFT_FROM = 10  # the stand-in policy's command (0-based) from which it pushes the left shoulder off


class DriftingPolicy(CommandSource):
    """The demonstrator's commands with the left arm's first joint pushed off by ``drift_rad`` from
    command ``DRIFT_FROM`` on (until ``drift_until``), named ``sknet`` as a policy's are."""

    name = "sknet"

    def __init__(self, world: World, seed: int, drift_rad: float, drift_until: int = STEPS) -> None:
        self.inner = ScriptedDemonstrator(world, seed=seed)
        self.drift_rad, self.drift_until = drift_rad, drift_until
        self.issued = 0

    def reset(self, observation: Observation) -> None:
        self.inner.reset(observation)
        self.issued = 0

    def command(self, observation: Observation) -> Command:
        targets = np.array(self.inner.command(observation).joint_targets_rad)
        if DRIFT_FROM <= self.issued < self.drift_until:
            targets[0] += self.drift_rad
        self.issued += 1
        return Command.from_array(targets, ImpedanceMode.HARD, self.name)


def test_the_rule_takes_over_beyond_the_corridor_and_hands_back_after_steps_back_within():
    rule = TakeoverRule(corridor_m=0.03, back_within_m=0.015, back_after_steps=3)
    assert rule.decide(False, 0.029) is None
    assert rule.decide(False, 0.031) == "take_over"
    # driving: back within 1.5 cm three steps in a row, an excursion in between starts the count again
    assert [rule.decide(True, d) for d in (0.02, 0.01, 0.01, 0.02, 0.01, 0.01)] == [None] * 6
    assert rule.decide(True, 0.012) == "hand_back"


def test_the_corridor_is_the_reference_path_near_now_and_the_operator_steps_from_the_nearest_state():
    k = np.arange(100, dtype=float)
    palm = np.stack([0.01 * k, np.zeros(100), np.zeros(100)], axis=1)  # 1 cm a step along x
    angles = np.repeat(0.01 * k[:, None], 14, axis=1)
    torques = np.zeros((100, 14))
    torques[:, 0] = 1.0
    reference = Reference(palm, angles, torques, window_steps=10)
    assert reference.distance_m(20, np.array([0.205, 0.02, 0.0])) == pytest.approx(0.02)  # off the segment
    assert reference.distance_m(20, np.array([0.50, 0.0, 0.0])) == pytest.approx(0.20)  # on the path, far ahead
    assert reference.distance_m(45, np.array([0.50, 0.0, 0.0])) == pytest.approx(0.0)
    assert reference.nearest(50, np.full(14, 0.523)) == 52
    assert reference.nearest(50, np.full(14, 0.9)) == 60  # the window's end
    targets = reference.next_targets_rad(50, np.full(14, 0.523))
    assert targets[1] == pytest.approx(0.53) and targets[0] > 0.53  # the next state, its load held (hard mode)


@pytest.fixture(scope="module")
def rollouts(tmp_path_factory):
    """Three 60-step scenes at 65 cm: a stand-in policy that stays on the demonstrator's path, one
    pushed off from step 10 on, and one pushed off for steps 10-19 only."""
    world = World(WorldConfig(bed_height_cm=65.0))
    out = {}
    try:
        with EpisodeLibrary(tmp_path_factory.mktemp("takeover"), create=True) as library:
            for name, drift, until in (("on path", 0.0, STEPS), ("pushed off", 0.25, STEPS),
                                       ("pushed briefly", 0.25, 20)):
                seed = 7
                placement = MannequinPlacement.sample(seed)
                policy = DriftingPolicy(world, seed, drift, until)
                result = record_takeover_rollout(world, library, policy, None, 65.0, seed, placement,
                                                 TakeoverRule(corridor_m=0.03, back_within_m=0.015,
                                                              back_after_steps=5), steps=STEPS)
                out[name] = (result, library.get(result.rollout_id), library.read(result.rollout_id),
                             library.get(result.reference_id))
    finally:
        world.close()
    return out


def test_a_policy_on_the_path_is_never_taken_over(rollouts):
    result, summary, data, reference = rollouts["on path"]
    assert result.takeovers == [] and result.operator_steps == 0 and result.max_distance_m < 0.01
    assert set(data.drivers) == {"sknet"} and summary.source == "policy"
    assert "takeover" not in summary.labels.tags and "rollout" in summary.labels.tags
    assert "relabel-only" in reference.labels.tags and reference.source == "scripted"


def test_pushed_off_the_operator_takes_over_brings_it_back_and_each_step_names_its_driver(rollouts):
    result, summary, data, _ = rollouts["pushed off"]
    assert result.takeovers, "a policy pushed 0.25 rad off at the shoulder leaves a 3 cm corridor"
    assert result.max_distance_m > 0.03
    start, end = result.takeovers[0]
    assert DRIFT_FROM < start < DRIFT_FROM + 10
    # each recorded step's driver: the policy's before, the operator's during each takeover
    expected = ["sknet"] * STEPS
    for a, b in result.takeovers:
        expected[a:b] = [OPERATOR_SOURCE] * (b - a)
    assert data.drivers == expected
    assert result.operator_steps == expected.count(OPERATOR_SOURCE)
    assert OPERATOR_SOURCE not in POLICY_DRIVERS  # `--imitate operator` learns these steps
    assert "takeover" in summary.labels.tags and f"{start}-{end}" in summary.labels.notes
    assert "checker: " in summary.labels.notes  # 60 steps lift nothing: the checker's reasons stay
    # the operator brought the palm back (it handed back), and the still pushing policy left again
    assert len(result.takeovers) >= 2 and end < STEPS
    assert summary.source == "policy" and set(data.impedance_mode.tolist()) == {"hard"}


def test_once_back_within_the_corridor_the_policy_drives_again(rollouts):
    result, _, data, _ = rollouts["pushed briefly"]
    assert len(result.takeovers) == 1
    start, end = result.takeovers[0]
    assert end < STEPS and set(data.drivers[end:]) == {"sknet"}
