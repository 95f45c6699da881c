"""The evaluation's per-step record is the checker's, and the plots of SPEC §10 are drawn from it."""

import numpy as np
import pytest
from PIL import Image

from studio.evaluation.plots import (
    DPI, FIGURE_SIZE_IN, HAND_HEIGHT_PNG, SKNET_AB_PNG, WRIST_TORQUE_PNG, has_sknet_weights, write_plots)
from studio.evaluation.runner import PolicySpec, TrialResult, run_trial
from studio.evaluation.success import WRIST_TORQUE_THRESHOLD_NM, TrialVerdict, reach_end_step

PNG_SIZE_PX = (int(FIGURE_SIZE_IN[0] * DPI), int(FIGURE_SIZE_IN[1] * DPI))
MAX_PNG_BYTES = 200_000


def test_a_trial_records_the_wrist_torque_and_hand_height_the_checker_judged(headless_world):
    """One scripted trial: a reading per step; the largest |τ6| over reaching is the verdict's, the
    lift onset is where |τ6| first goes over 1 N·m after the insertion; the demonstrator has no a / b."""
    steps = 260
    result = run_trial(PolicySpec(kind="scripted"), 62.0, 0, 0, steps=steps, world=headless_world)
    verdict = result.verdict
    assert verdict.reaching_success and verdict.lifting_success, verdict.reasons
    assert len(result.wrist_torque_nm) == len(result.left_hand_height_m) == steps
    tau = np.abs(result.wrist_torque_nm)
    end = reach_end_step(verdict.insertion_step, verdict.lift_onset_step, steps)
    assert end == verdict.lift_onset_step
    assert float(tau[:end].max()) == verdict.max_reach_wrist_torque_nm
    assert tau[end] > WRIST_TORQUE_THRESHOLD_NM >= tau[verdict.insertion_step:end].max()
    assert 0.60 < min(result.left_hand_height_m) < 0.70  # the palm goes down to a 62 cm bed
    assert result.sk_a is None and result.sk_b is None


def _trial(height_cm: float, k: int, steps: int, sknet: bool, rng: np.random.Generator) -> TrialResult:
    """A made-up trial shaped like a real one: low torque while reaching, over 1 N·m from the lift on."""
    onset = int(steps * 0.55) + int(rng.integers(-5, 5))
    t = np.arange(steps)
    tau = np.where(t < onset, 0.2 * rng.random(steps), 1.2 + 4.0 * (1 - np.exp(-(t - onset) / 20)))
    hand = height_cm / 100 + 0.05 + 0.5 * np.clip(np.abs(t - onset) / onset, 0, 1) + rng.normal(0, 0.003, steps)
    a = np.clip(0.3 + 0.05 * np.sin(t / 15 + k) + rng.normal(0, 0.01, steps), 0, 1).round(4)
    verdict = TrialVerdict(reaching_success=True, lifting_success=True, insertion_step=onset - 20,
                           lift_onset_step=onset, max_reach_wrist_torque_nm=float(tau[:onset].max()),
                           max_torso_pitch_deg=30.0, reasons=[])
    weights = {"sk_a": {"angle": (1 - a).tolist(), "torque": a.tolist()},
               "sk_b": {"angle": a.tolist(), "torque": (1 - a).tolist()}} if sknet else {}
    return TrialResult(policy="sknet" if sknet else "scripted", bed_height_cm=height_cm, trial=k, seed=k,
                       verdict=verdict, left_hand_height_m=hand.tolist(), wrist_torque_nm=tau.tolist(), **weights)


def _check_png(path) -> None:
    assert path.stat().st_size <= MAX_PNG_BYTES, (path.name, path.stat().st_size)
    with Image.open(path) as image:
        assert image.format == "PNG"
        assert image.size == PNG_SIZE_PX


def test_a_full_table_of_trials_gives_three_small_pngs(tmp_path):
    """30 trials at each of the six heights (a full `studio eval`): every plot stays a small 800×400 PNG."""
    rng = np.random.default_rng(0)
    results = [_trial(h, k, 260, True, rng) for h in (56.0, 59.0, 62.0, 65.0, 68.0, 71.0) for k in range(30)]
    written = write_plots(results, tmp_path / "made" / "here")
    assert [p.name for p in written] == [WRIST_TORQUE_PNG, HAND_HEIGHT_PNG, SKNET_AB_PNG]
    for path in written:
        assert path.parent == tmp_path / "made" / "here"
        _check_png(path)


def test_trials_without_a_b_skip_the_sknet_plot(tmp_path):
    rng = np.random.default_rng(1)
    results = [_trial(h, 0, 120, False, rng) for h in (59.0, 65.0)]
    assert not has_sknet_weights(results)
    written = write_plots(results, tmp_path)
    assert [p.name for p in written] == [WRIST_TORQUE_PNG, HAND_HEIGHT_PNG]
    assert not (tmp_path / SKNET_AB_PNG).exists()
    assert has_sknet_weights(results + [_trial(62.0, 0, 120, True, rng)])


def test_no_trials_is_refused_and_writes_nothing(tmp_path):
    with pytest.raises(ValueError, match="no trials"):
        write_plots([], tmp_path / "plots")
    assert not (tmp_path / "plots").exists()


def test_the_server_does_not_import_matplotlib_with_the_evaluation_runner():
    """The plots module is the only place matplotlib is imported: loading the runner does not."""
    import subprocess
    import sys

    code = "import sys, studio.evaluation.runner, studio.commands.evaluate; print('matplotlib' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"
