"""`studio average`: the weighted mean of checkpoints fine-tuned from one start is a policy;
checkpoints that read their inputs differently are refused and nothing is written."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from policy.average import average_checkpoints, save_average
from policy.checkpoint import checkpoint_hash, load_checkpoint, save_checkpoint
from policy.config import TrainConfig
from policy.data import SequenceDataset
from policy.drive import DriveSettings
from policy.exceptions import CheckpointError
from policy.infer import PolicyRunner
from policy.model import ModelConfig
from policy.train import Trainer
from studio.bench.policy import synthetic_episodes
from studio.commands.main import main as studio_main
from studio.sim.types import ImpedanceMode, Observation
from policy_support import one_torch_thread  # noqa: F401  (autouse fixture)

STEPS = 12


@pytest.fixture(scope="module")
def episodes():
    return synthetic_episodes(3, STEPS, seed=7)


def _checkpoint(path, episodes, joint_output: float, seed: int = 0, hidden_size: int = 64,
                drive: DriveSettings | None = None):
    """A policy whose joint head always says ``joint_output`` (normalised) in every channel."""
    trainer = Trainer(TrainConfig(model=ModelConfig(hidden_size=hidden_size), sequence_steps=STEPS, seed=seed),
                      SequenceDataset(episodes, sequence_steps=STEPS))
    with torch.no_grad():
        trainer.model.joint_head.weight.zero_()
        trainer.model.joint_head.bias.fill_(joint_output)
    metadata = trainer.metadata(float(joint_output), 1.0).model_copy(update={"drive": drive})
    return save_checkpoint(path, trainer.model, metadata)


def _first_command(path, episode) -> np.ndarray:
    obs = Observation(step=0, time_s=0.0, joint_angles_rad=episode.joint_angles_rad[0],
                      joint_velocities_rad_s=np.zeros(14), joint_torques_nm=episode.joint_torques_nm[0],
                      commanded_angles_rad=episode.joint_angles_rad[0], impedance_mode=ImpedanceMode.HARD,
                      left_image=episode.images_left[0], right_image=episode.images_right[0])
    runner = PolicyRunner.load(path)
    runner.reset(obs)
    return runner.step(obs).joint_targets_rad


def test_the_average_is_the_weighted_mean_of_the_weights_and_drives_as_one(tmp_path, episodes):
    a = _checkpoint(tmp_path / "a.pt", episodes, 0.2, seed=0)
    b = _checkpoint(tmp_path / "b.pt", episodes, 0.6, seed=1)  # another initialisation: every weight differs
    out = tmp_path / "soup" / "avg.pt"
    save_average(out, [a, b], weights=[1.0, 3.0])
    averaged, wa, wb = (load_checkpoint(p) for p in (out, a, b))
    for key, value in averaged.state_dict.items():
        torch.testing.assert_close(value, 0.25 * wa.state_dict[key] + 0.75 * wb.state_dict[key])
    assert not torch.equal(wa.state_dict["lstm.weight_ih_l0"], wb.state_dict["lstm.weight_ih_l0"])
    # a head saying 0.2 and one saying 0.6, averaged 1:3, say 0.5: half-way up every joint's range
    bounds = averaged.metadata.bounds
    lo, hi = np.array(bounds.angle_min_rad), np.array(bounds.angle_max_rad)
    np.testing.assert_allclose(_first_command(out, episodes[0]), lo + 0.5 * (hi - lo), atol=1e-5)
    meta = averaged.metadata
    assert [(s.path, s.sha256_16, s.weight) for s in meta.averaged_from] == [
        (str(a), checkpoint_hash(a), 0.25), (str(b), checkpoint_hash(b), 0.75)]
    assert meta.validation_loss is None and meta.train_loss == pytest.approx(0.25 * 0.2 + 0.75 * 0.6)
    assert meta.data_hash not in (wa.metadata.data_hash, wb.metadata.data_hash)
    assert meta.bounds == wa.metadata.bounds and meta.model == wa.metadata.model


def test_checkpoints_that_read_their_inputs_differently_are_refused(tmp_path, episodes):
    a = _checkpoint(tmp_path / "a.pt", episodes, 0.2)
    wider = _checkpoint(tmp_path / "wider.pt", episodes, 0.2, hidden_size=32)
    other_bounds = _checkpoint(tmp_path / "bounds.pt", episodes[:1], 0.2)  # bounds fitted on one episode only
    with pytest.raises(CheckpointError, match="differs from .* in its model"):
        average_checkpoints([a, wider])
    with pytest.raises(CheckpointError, match="differs from .* in its bounds"):
        average_checkpoints([a, other_bounds])
    # the average names one drive, so its sources must name the same (naming none is naming the defaults)
    led = _checkpoint(tmp_path / "led.pt", episodes, 0.2, drive=DriveSettings(torque_feedforward="right"))
    with pytest.raises(CheckpointError, match="names another drive than"):
        average_checkpoints([a, led])
    defaults = _checkpoint(tmp_path / "defaults.pt", episodes, 0.4, drive=DriveSettings())
    assert average_checkpoints([a, defaults]).metadata.drive is None
    assert average_checkpoints([led, led]).metadata.drive == DriveSettings(torque_feedforward="right")
    with pytest.raises(CheckpointError, match="at least 2 checkpoints, got 1"):
        average_checkpoints([a])
    with pytest.raises(CheckpointError, match="1 weights for 2 checkpoints"):
        average_checkpoints([a, a], weights=[1.0])
    with pytest.raises(CheckpointError, match="weights must be positive"):
        average_checkpoints([a, a], weights=[1.0, -1.0])
    with pytest.raises(CheckpointError, match="weights must be positive and finite"):
        average_checkpoints([a, a], weights=[float("inf"), 1.0])
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        average_checkpoints([a, tmp_path / "missing.pt"])


def test_cli_writes_the_average_and_refuses_without_touching_files(tmp_path, episodes, capsys):
    a = _checkpoint(tmp_path / "a.pt", episodes, 0.2)
    b = _checkpoint(tmp_path / "b.pt", episodes, 0.6, seed=1)
    out = tmp_path / "avg.pt"
    assert studio_main(["average", str(a), str(b), "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["out"] == str(out) and [s["weight"] for s in report["averaged_from"]] == [0.5, 0.5]
    written = out.read_bytes()
    # an existing --out is never overwritten, and a junk or mismatched input writes nothing
    assert studio_main(["average", str(a), str(b), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err and out.read_bytes() == written
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    assert studio_main(["average", str(a), str(junk), "--out", str(tmp_path / "x.pt")]) == 2
    assert "not a readable checkpoint" in capsys.readouterr().err and not (tmp_path / "x.pt").exists()
    # the probe needs the one training set a checkpoint was trained on, which an average does not have
    assert studio_main(["probe", "--checkpoint", str(out)]) == 2
    assert "is a weight average" in capsys.readouterr().err
    with pytest.raises(SystemExit) as usage:  # argparse's own refusal: exit status 2
        studio_main(["average", str(a), str(b), "--weights", "1,x", "--out", str(tmp_path / "y.pt")])
    assert usage.value.code == 2 and "comma-separated numbers" in capsys.readouterr().err
    assert not (tmp_path / "y.pt").exists()
