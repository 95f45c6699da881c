"""What a checkpoint says about how it is driven (policy.checkpoint.checkpoint_drive, check_drivable),
read with values, and the command-line drive options that settle a disagreement."""

from __future__ import annotations

import argparse

import pytest
from pydantic import ValidationError

from policy.checkpoint import check_drivable, checkpoint_drive, load_checkpoint, save_checkpoint
from policy.config import TrainConfig
from policy.data import SequenceDataset
from policy.drive import DriveSettings
from policy.exceptions import CheckpointError, DisagreeingDrives
from policy.model import ModelConfig
from policy.train import Trainer
from studio.bench.policy import synthetic_episodes
from studio.commands.options import add_drive_arguments, drive_settings_from
from policy_support import one_torch_thread  # noqa: F401  (autouse fixture)

STEPS = 12


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    """An untrained sknet whose metadata names no drive (what its weights predict does not matter here)."""
    dataset = SequenceDataset(synthetic_episodes(2, STEPS, seed=5), sequence_steps=STEPS)
    trainer = Trainer(TrainConfig(model=ModelConfig(kind="sknet"), sequence_steps=STEPS), dataset)
    return save_checkpoint(tmp_path_factory.mktemp("drive") / "plain.pt", trainer.model, trainer.metadata(1.0, 1.0))


def _naming(path, **drive):
    """The checkpoint at ``path`` re-saved naming ``drive`` in its metadata."""
    c = load_checkpoint(path)
    out = path.with_name(f"{path.stem}_{'_'.join(f'{k}-{v}' for k, v in drive.items())}.pt")
    return save_checkpoint(out, c.build_model(), c.metadata.model_copy(update={"drive": DriveSettings(**drive)}))


def test_a_setting_not_given_is_the_checkpoints_own_and_one_given_overrides_it(plain):
    led = _naming(plain, torque_feedforward="right", temporal_ensemble=0.5)
    assert checkpoint_drive([plain]) == DriveSettings()  # naming none: the defaults
    assert checkpoint_drive([led]) == DriveSettings(torque_feedforward="right", temporal_ensemble=0.5)
    assert checkpoint_drive([led], {"torque_feedforward": "none"}) == DriveSettings(temporal_ensemble=0.5)
    given = {"velocity_feedforward": False}
    assert checkpoint_drive([], given) == DriveSettings(velocity_feedforward=False)  # no checkpoint: the defaults
    assert checkpoint_drive(["no/such.pt"], {**given, "temporal_ensemble": None, "torque_feedforward": "both"}) == \
        DriveSettings(velocity_feedforward=False, torque_feedforward="both")  # all given: nothing read
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        checkpoint_drive(["no/such.pt"], given)
    with pytest.raises(ValidationError):
        checkpoint_drive([], {"temporal_ensemble": float("nan")})


def test_an_ensemble_naming_different_drives_is_refused_with_the_setting_and_the_option_that_settles_it(plain):
    led = _naming(plain, torque_feedforward="right")
    with pytest.raises(DisagreeingDrives) as refused:
        checkpoint_drive([led, plain])
    assert refused.value.setting == "torque_feedforward"
    assert f"{led}: right" in str(refused.value) and f"{plain}: none" in str(refused.value)
    assert checkpoint_drive([led, plain], {"torque_feedforward": "right"}).torque_feedforward == "right"
    # where they agree, one that names a setting the others leave at its default still agrees
    assert checkpoint_drive([_naming(plain, torque_feedforward="none"), plain]) == DriveSettings()

    parser = argparse.ArgumentParser()
    add_drive_arguments(parser)
    with pytest.raises(ValueError, match="give --torque-feedforward on the command line"):
        drive_settings_from(parser.parse_args([]), [led, plain])
    settled = drive_settings_from(parser.parse_args(["--torque-feedforward", "both", "--no-feedforward"]), [led, plain])
    assert settled == DriveSettings(torque_feedforward="both", velocity_feedforward=False)
    with pytest.raises(ValueError, match="--temporal-ensemble: the decay must be a finite number"):
        drive_settings_from(parser.parse_args(["--temporal-ensemble", "inf"]), [plain])


def test_temporal_ensembling_is_refused_for_a_policy_that_predicts_one_step(plain):
    check_drivable(DriveSettings(torque_feedforward="right"), [plain])  # nothing to ensemble: any policy
    with pytest.raises(ValueError, match="predicts one step"):
        check_drivable(DriveSettings(temporal_ensemble=0.1), [plain])
