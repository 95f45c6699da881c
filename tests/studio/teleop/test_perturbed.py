"""A source pushed off its path (`studio.teleop.perturbed`): the slowly wandering push itself,
the wrapper that adds it to any source's joint targets, and `studio eval --noise-rad`."""

import json
import subprocess
import sys

import numpy as np
import pytest

from studio.evaluation.runner import PolicySpec, make_source, run_trial
from studio.sim.types import Command, ImpedanceMode
from studio.control.source import CommandSource
from studio.teleop.perturbed import CommandNoise, PerturbedSource


class _Constant(CommandSource):
    name = "constant"

    def __init__(self, value: float, mode: ImpedanceMode) -> None:
        self.value, self.mode, self.resets = value, mode, 0

    def reset(self, observation) -> None:
        self.resets += 1

    def command(self, observation) -> Command:
        return Command.from_array(np.full(14, self.value), self.mode, "constant")


def test_command_noise_wanders_with_the_asked_spread_and_correlation_time_and_replays_after_reset():
    noise = CommandNoise(std_rad=0.02, tau_s=0.5, seed=4, joints=3)
    first = noise.sample()
    assert np.abs(first).max() < 0.02  # it starts at 0: one step in, a fraction of sigma
    draws = np.array([first] + [noise.sample() for _ in range(40_000)])
    settled = draws[200:]  # after 10 s = 20 tau
    assert np.allclose(settled.std(axis=0), 0.02, rtol=0.08)
    lag1 = [np.corrcoef(settled[:-1, j], settled[1:, j])[0, 1] for j in range(3)]
    assert np.allclose(lag1, np.exp(-0.05 / 0.5), atol=0.01)  # rho = exp(-dt / tau), 0.905
    lag10 = [np.corrcoef(settled[:-10, j], settled[10:, j])[0, 1] for j in range(3)]
    assert np.allclose(lag10, np.exp(-0.5 / 0.5), atol=0.03)  # one tau later: 1/e
    noise.reset()
    np.testing.assert_array_equal(noise.sample(), first)  # the scene's seed fixes the draws
    assert not np.allclose(CommandNoise(0.02, 0.5, seed=5, joints=3).sample(), first)
    with pytest.raises(ValueError, match="correlation time"):
        CommandNoise(0.02, 0.0, seed=0)


def test_a_perturbed_source_adds_the_push_to_its_sources_targets_and_keeps_its_mode_and_name():
    inner = _Constant(0.3, ImpedanceMode.SOFT)
    source = PerturbedSource(inner, CommandNoise(0.05, 0.3, seed=9))
    reference = CommandNoise(0.05, 0.3, seed=9)
    source.reset(None)
    commands = [source.command(None) for _ in range(5)]
    pushed = [c.as_array() - 0.3 for c in commands]
    np.testing.assert_allclose(pushed, [reference.sample() for _ in range(5)], atol=1e-12)
    assert all(c.impedance_mode == ImpedanceMode.SOFT and c.source == "constant" for c in commands)
    assert source.name == "constant" and inner.resets == 1
    source.reset(None)  # a new episode starts the push from 0 again, and resets the source
    np.testing.assert_allclose(source.command(None).as_array() - 0.3, pushed[0], atol=1e-12)
    assert inner.resets == 2


def test_an_eval_trial_with_noise_is_pushed_off_reproducibly_and_without_it_is_not(headless_world):
    plain = PolicySpec(kind="scripted")
    pushed = PolicySpec(kind="scripted", noise_rad=0.05, noise_tau_s=0.3)
    assert not isinstance(make_source(plain, headless_world, 1), PerturbedSource)
    source = make_source(pushed, headless_world, 7)
    assert isinstance(source, PerturbedSource)
    # the push is the spec's, seeded by the trial's seed (so each trial has its own)
    assert (source.noise.std_rad, source.noise.tau_s, source.noise.seed) == (0.05, 0.3, 7)
    assert source.phase == "reach"  # the wrapped source's own attributes read through
    runs = [run_trial(spec, 65.0, trial=0, seed=3, steps=40, world=headless_world) for spec in (plain, pushed, pushed)]
    heights = [np.asarray(r.left_hand_height_m) for r in runs]
    assert runs[1].policy == "scripted"  # a pushed source's trials are still its own
    assert np.abs(heights[1] - heights[0]).max() > 1e-3  # the push moves the hand
    np.testing.assert_array_equal(heights[1], heights[2])  # the trial's seed fixes the push
    with pytest.raises(ValueError):
        PolicySpec(kind="scripted", noise_rad=0.5)


def _studio(*args):
    return subprocess.run([sys.executable, "-m", "studio", *args], capture_output=True, text=True, timeout=300)


def test_eval_cli_reports_the_push_it_ran_under_and_refuses_a_bad_one():
    proc = _studio("eval", "--policy", "scripted", "--trials", "1", "--bed-heights", "59", "--steps", "20",
                   "--noise-rad", "0.01", "--noise-tau-s", "0.4", "--workers", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["command_noise"] == {"noise_rad": 0.01, "noise_tau_s": 0.4}
    for args, message in ((["--noise-rad", "-0.1"], "--noise-rad"), (["--noise-rad", "0.3"], "--noise-rad"),
                          (["--noise-rad", "nan"], "--noise-rad"), (["--noise-tau-s", "0"], "--noise-tau-s"),
                          (["--noise-tau-s", "nan"], "--noise-tau-s"), (["--noise-tau-s", "5"], "--noise-tau-s")):
        refused = _studio("eval", "--policy", "scripted", "--trials", "1", *args, "--json")
        assert refused.returncode == 2 and message in refused.stderr and refused.stdout == "", args
