"""The policies that ship in policy/pretrained/ load and still do the task closed loop.

The default is iteration 13xs of `studio headline`'s chain fine-tuned twice by its
`studio improve` rounds; round 1 and its start, 13xs (improve's --start), ship beside it. This
guards them against a change to the world, the command path or the inference that would leave
them unable to reach and lift.
"""

import json
import subprocess
import sys

import pytest

from policy.checkpoint import load_checkpoint
from policy.pretrained import PRETRAINED_13XS, PRETRAINED_FT1, PRETRAINED_SKNET


@pytest.mark.parametrize("path", [PRETRAINED_SKNET, PRETRAINED_FT1, PRETRAINED_13XS], ids=["default", "ft1", "13xs"])
def test_the_shipped_policies_load_as_weights_only_sknet_checkpoints(path):
    checkpoint = load_checkpoint(path)
    assert checkpoint.metadata.model.kind == "sknet"
    assert checkpoint.resume == {}  # no optimiser state shipped
    checkpoint.build_model()


def test_the_default_policy_names_round_one_and_round_one_names_13xs_as_the_checkpoints_they_came_from():
    """So `studio train --init` provenance in the shipped metadata leads, file by file, back to 13xs."""
    root = PRETRAINED_SKNET.parents[2]
    for path, start in ((PRETRAINED_SKNET, "policy/pretrained/sknet_ft1.pt"),
                        (PRETRAINED_FT1, "policy/pretrained/sknet_13xs.pt")):
        assert load_checkpoint(path).metadata.train_config.init_checkpoint == start
        assert (root / start).is_file()
    weights = [load_checkpoint(p).state_dict for p in (PRETRAINED_SKNET, PRETRAINED_FT1)]
    assert any(not (weights[0][k] == weights[1][k]).all() for k in weights[0])  # two rounds, two policies


def test_the_fine_tunes_name_the_torque_lead_as_their_drive_and_13xs_names_none():
    """Both fine-tunes were trained on rollouts driven with --torque-feedforward right, and their
    headline rows are measured so: `studio eval --checkpoint` drives them that way by default."""
    for path in (PRETRAINED_SKNET, PRETRAINED_FT1):
        assert load_checkpoint(path).metadata.drive.torque_feedforward == "right"
    assert load_checkpoint(PRETRAINED_13XS).metadata.drive is None


def test_the_shipped_policy_reaches_and_lifts_at_a_known_and_an_unknown_height():
    proc = subprocess.run(
        [sys.executable, "-m", "studio", "eval", "--checkpoint", str(PRETRAINED_SKNET), "--trials", "2",
         "--bed-heights", "62,65", "--workers", "2", "--json"],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["policy"] == "sknet"
    assert [(r["bed_height_cm"], r["known"]) for r in out["results"]] == [(62, False), (65, True)]
    for row in out["results"]:
        assert row["reaching_success"] == 2 and row["lifting_success"] == 2, row


def test_the_torque_lead_puts_the_shipped_13xs_right_hand_on_the_knee_it_hovers_over():
    """13xs at eval seed 10, 65 cm, trial 28: driven by default the right palm hovers over the knee (it
    touched only after the lift began: the trial failed on the knee, measured here); with the right
    arm's command led by its predicted torque (--torque-feedforward right) the palm sits lower on
    the knee before the lift and the trial reaches and lifts."""
    import numpy as np

    from studio.evaluation.runner import PolicySpec, drive, make_source
    from studio.evaluation.scenes import trial_seed
    from studio.evaluation.success import judge
    from studio.sim.world import MannequinPlacement, World, WorldConfig

    world = World(WorldConfig())
    seed = trial_seed(10, 65.0, 28)
    over_knee_cm, verdicts = {}, {}
    for lead in ("none", "right"):
        observation = world.reset(bed_height_cm=65.0, placement=MannequinPlacement.sample(seed))
        source = make_source(PolicySpec(kind="checkpoint", checkpoint=str(PRETRAINED_13XS), torque_feedforward=lead),
                             world, seed)
        heights = []

        def palm_over_knee(t, _read):
            if 100 <= t < 130:  # the right hand at the knee, before the lift
                truth = world.truth()
                heights.append(100 * (truth.right_palm_pos_m[2] - truth.knee_near_pos_m[2]))

        verdicts[lead] = judge(drive(world, source, observation, 260, on_step=palm_over_knee))
        over_knee_cm[lead] = float(np.mean(heights))
    world.close()
    assert over_knee_cm["right"] < over_knee_cm["none"] - 0.3, over_knee_cm  # pressed down onto the knee
    assert verdicts["right"].reaching_success and verdicts["right"].lifting_success, verdicts["right"].reasons
