"""`studio train`'s settings: the few user options, ``--config FILE`` and ``--set PATH=VALUE`` over
every :class:`TrainConfig` field, ``--list-settings`` read off the fields, and the precedence
defaults < the --init checkpoint's drive < --config < --set < user options. No training runs here
(the settings a run is started with are what :func:`config_from_args` returns; the trainings that
take them are in test_policy_train.py)."""

from __future__ import annotations

import json

import pytest
from pydantic import BaseModel

from policy.checkpoint import load_checkpoint
from policy.config import TrainConfig
from policy.drive import DriveSettings
from policy.pretrained import PRETRAINED_13XS, PRETRAINED_FT1, PRETRAINED_SKNET
from studio.commands.exceptions import CommandError
from studio.commands.main import build_parser
from studio.commands.main import main as studio_main
from studio.commands.settings import nested_model, settings
from studio.commands.train import config_from_args

USER_OPTIONS = {"--help", "--data", "--episodes", "--validation-episodes", "--success-only", "--tag", "--source",
                "--model", "--init", "--imitate", "--epochs", "--seed", "--out", "--resume", "--threads", "--device", "--json",
                "--progress-jsonl", "--config", "--set", "--list-settings"}


def _args(*argv: str):
    return build_parser("train").parse_args(["train", *argv])


def _leaves(model: type[BaseModel], prefix: str = "") -> list[str]:
    """Every leaf field's dotted path, walked here independently of the code under test."""
    paths = []
    for name, field in model.model_fields.items():
        annotation = field.annotation
        inner = annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else next(
            (a for a in getattr(annotation, "__args__", ()) if isinstance(a, type) and issubclass(a, BaseModel)),
            None)
        paths += _leaves(inner, f"{prefix}{name}.") if inner is not None else [prefix + name]
    return paths


def test_the_help_has_the_user_options_only():
    parser = build_parser("train")
    train = next(a for a in parser._actions if a.dest == "command").choices["train"]
    assert {a.option_strings[-1] for a in train._actions if a.option_strings} == USER_OPTIONS


def test_list_settings_prints_every_field_with_its_type_default_and_what_it_does(capsys):
    assert studio_main(["train", "--list-settings", "--json"]) == 0
    rows = {row["path"]: row for row in json.loads(capsys.readouterr().out)}
    assert list(rows) == _leaves(TrainConfig) and len(rows) > 50
    assert all(row["description"].strip() and row["type"] for row in rows.values())
    assert rows["model.temperature"]["type"] == "float > 0" and rows["model.temperature"]["default"] == 0.001
    assert rows["learning_rate"]["type"] == "float > 0, <= 1" and rows["learning_rate"]["default"] == 0.002
    assert rows["drive.torque_feedforward"]["type"] == "none|right|both"
    assert rows["loss_weights.angle_channels"]["type"] == "[float, ...] or null"
    assert rows["lr_schedule_epochs"]["type"] == "int >= 1, or null"
    assert rows["augmentation.right_dx_noise_cm"]["description"].startswith("Shift I_r(0)'s attention points")
    assert rows["epochs"]["option"] == "--epochs" and "option" not in rows["learning_rate"]
    defaults = TrainConfig().model_dump(mode="json")
    for path, row in rows.items():  # each default is the config's own
        value = defaults
        for part in path.split("."):
            value = value[part] if value is not None else None
        assert row["default"] == value or (path.startswith("drive.") and defaults["drive"] is None), path
    assert studio_main(["train", "--list-settings"]) == 0
    text = capsys.readouterr().out
    assert "  model.joint_horizon  (int >= 1, <= 50; default 1)" in text and "drive.*  The drive" in text
    assert all(f"  {path}  (" in text for path in rows)


def test_config_file_set_and_user_options_stack_in_that_order(tmp_path):
    yaml_file = tmp_path / "run.yaml"
    yaml_file.write_text("learning_rate: 0.001\nepochs: 7\nseed: 5\nmodel:\n  temperature: 0.05\n"
                         "  joint_horizon: 10\nloss_weights:\n  angle_channels: [6, 1.5, 3, 5, 1, 1.5, 1, 6, 1.5, 3, "
                         "5, 1, 1.5, 1]\nselection:\n  tags: [a]\n")
    config = config_from_args(_args("--config", str(yaml_file), "--set", "learning_rate=0.0005",
                                    "--set", "model.kind=baseline", "--epochs", "3", "--tag", "b"))
    assert config.learning_rate == 0.0005  # --set over --config
    assert config.epochs == 3 and config.selection.tags == ("b",)  # user options over both
    assert config.seed == 5 and config.model.temperature == 0.05 and config.model.joint_horizon == 10  # --config
    assert config.model.kind == "baseline" and config.loss_weights.angle_channels[0] == 6.0
    assert config.batch_size == TrainConfig().batch_size  # untouched: the default
    assert config_from_args(_args("--config", str(yaml_file), "--model", "sknet",
                                  "--set", "model.kind=baseline")).model.kind == "sknet"
    json_file = tmp_path / "run.json"
    json_file.write_text(json.dumps({"lr_schedule": "constant", "augmentation": {"joint_noise_std": 0.03}}))
    config = config_from_args(_args("--config", str(json_file), "--set", "bf16_convolutions=false",
                                    "--set", "grad_clip_norm=null", "--set", "selection.source=scripted"))
    assert config.lr_schedule == "constant" and config.augmentation.joint_noise_std == 0.03
    assert config.bf16_convolutions is False and config.grad_clip_norm is None
    assert config.selection.source == "scripted"  # a value that is not JSON is text
    assert config.augmentation.brightness == TrainConfig().augmentation.brightness  # a group set in part


def test_a_shipped_checkpoints_settings_given_back_as_a_file_are_the_same_settings(tmp_path):
    """A run's config.json (here: the shipped fine-tune's, with its start where it lies here) is a
    --config file: the same TrainConfig comes back, its non-default knobs included."""
    stored = load_checkpoint(PRETRAINED_SKNET).metadata.train_config
    stored = stored.model_copy(update={"init_checkpoint": str(PRETRAINED_FT1)})
    (tmp_path / "config.json").write_text(stored.model_dump_json(indent=2))
    assert config_from_args(_args("--config", str(tmp_path / "config.json"))) == stored
    assert stored.anchor_weight == 0.05 and stored.model.joint_horizon == 10  # knobs set away from the defaults


def test_a_config_json_written_before_a_field_was_split_still_reads_but_set_takes_todays_names(tmp_path):
    """An old run's config.json as --config: the keys the models still read (LossWeights' single
    ``joint``, ModelConfig's ``joint_residual``) come through; --set names only today's fields."""
    old = tmp_path / "config.json"
    old.write_text(json.dumps({"loss_weights": {"joint": 5.0}, "model": {"joint_residual": False}}))
    config = config_from_args(_args("--config", str(old)))
    assert config.loss_weights.angle == 5.0 and config.loss_weights.torque == 5.0
    assert config.model.joint_prediction == "absolute"
    with pytest.raises(CommandError, match="no setting 'loss_weights.joint'"):
        config_from_args(_args("--set", "loss_weights.joint=5"))


def test_init_gives_its_architecture_and_compensation_and_each_drive_setting_not_given():
    start = load_checkpoint(PRETRAINED_SKNET).metadata
    assert start.drive == DriveSettings(torque_feedforward="right")
    config = config_from_args(_args("--init", str(PRETRAINED_SKNET), "--set", "drive.temporal_ensemble=0.5",
                                    "--set", "model.temperature=0.01", "--model", "baseline"))
    assert config.model == start.model  # its weights carry its architecture: what was given gives way
    assert config.compensation == start.train_config.compensation
    # a chunked start can be ensembled: checked against its horizon (10), not the default 1
    assert config.drive == DriveSettings(torque_feedforward="right", temporal_ensemble=0.5)
    config = config_from_args(_args("--init", str(PRETRAINED_SKNET), "--set", "drive.torque_feedforward=none"))
    assert config.drive == DriveSettings(torque_feedforward="none")
    assert config_from_args(_args("--init", str(PRETRAINED_13XS))).drive is None  # none given: the start's


@pytest.mark.parametrize("argv, says", [
    (["--set", "lr=0.0005"], "no setting 'lr'; did you mean learning_rate"),
    (["--set", "model.attention_temperature=0.05"], "did you mean model.temperature"),
    (["--set", "epochs.x=1"], "epochs is a single setting, not a group"),
    (["--set", "learning_rate"], "expected PATH=VALUE"),
    (["--set", "learning_rate=fast"], "invalid setting learning_rate (from --set learning_rate=fast): "
                                      "Input should be a valid number"),
    (["--set", "lr_schedule=linear"], "invalid setting lr_schedule"),
    (["--set", "selection.ids=a,b"], "a list is written as JSON"),
    (["--set", "drive.torque_feedforward=left"], "'none', 'right' or 'both', got \"left\""),
    (["--seed", "1", "--set", "threads=0"], "invalid setting threads (from --set threads=0)"),
    (["--threads", "0"], "invalid setting threads (from --threads)"),
    (["--init", "/nonexistent/start.pt"], "--init /nonexistent/start.pt: no checkpoint at"),
])
def test_a_bad_setting_is_one_line_naming_it_and_what_it_takes(argv, says, tmp_path, capsys):
    assert studio_main(["train", "--out", str(tmp_path / "run"), *argv]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_a_bad_config_file_is_one_line_naming_the_file(tmp_path, capsys):
    for name, text, says in (("typo.yaml", "model:\n  temprature: 0.05\n",
                              "no setting 'model.temprature' (from --config"),
                             ("broken.yaml", "learning_rate: [0.1\n", "not valid YAML"),
                             ("broken.json", "{", "not valid JSON"),
                             ("list.yaml", "- 1\n", "expected a mapping of settings"),
                             ("zero.yaml", "epochs: 0\n", "invalid setting epochs (from --config")):
        (tmp_path / name).write_text(text)
        assert studio_main(["train", "--out", str(tmp_path / "run"), "--config", str(tmp_path / name)]) == 2
        err = capsys.readouterr().err
        assert says in err and str(tmp_path / name) in err and len(err.strip().splitlines()) == 1, name
    assert studio_main(["train", "--out", str(tmp_path / "run"), "--config", str(tmp_path / "missing.yaml")]) == 2
    assert "cannot read it" in capsys.readouterr().err


def test_out_is_needed_to_train_but_not_to_list(capsys):
    assert studio_main(["train"]) == 2
    assert "--out RUN_DIR is required" in capsys.readouterr().err


def test_the_walk_finds_optional_nested_models():
    assert nested_model(TrainConfig.model_fields["drive"].annotation) is DriveSettings
    assert nested_model(TrainConfig.model_fields["threads"].annotation) is None
    assert {s.path for s in settings(DriveSettings)} == {"velocity_feedforward", "temporal_ensemble",
                                                         "torque_feedforward"}
    with pytest.raises(CommandError, match="no setting"):
        config_from_args(_args("--set", "drive.lead=1"))


def test_a_reader_that_stops_early_ends_the_listing_quietly():
    """`studio train --list-settings | head -3` prints three lines and no traceback; with a reader
    gone before the first write (`| true`, the command takes a second to start) the pipe is surely broken."""
    import os
    import subprocess
    import sys

    done = subprocess.run(f"{sys.executable} -m studio train --list-settings | head -3", shell=True,
                          capture_output=True, text=True, timeout=120, env={**os.environ, "MUJOCO_GL": "egl"})
    assert len(done.stdout.splitlines()) == 3
    assert "Traceback" not in done.stderr and "BrokenPipe" not in done.stderr, done.stderr
    gone = subprocess.run(f"set -o pipefail; {sys.executable} -m studio train --list-settings | true", shell=True,
                          executable="/bin/bash", capture_output=True, text=True, timeout=120,
                          env={**os.environ, "MUJOCO_GL": "egl"})
    assert gone.returncode == 0 and gone.stderr == "", gone.stderr
