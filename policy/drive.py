"""How a checkpoint's predictions become commands: one settings model for every caller.

`studio eval` (:class:`studio.evaluation.runner.PolicySpec`) and `studio dagger`
(:class:`policy.dagger.RolloutSettings`) both inherit :class:`DriveSettings` and add its
options with :func:`add_drive_arguments`, so a policy is driven the same way wherever it
drives; :class:`policy.infer.PolicySource` does the work. A checkpoint can name its own drive
(:attr:`policy.config.CheckpointMetadata.drive`), which applies to each drive option not given.
Light on purpose (no torch at import): a scripted evaluation imports it without loading the model
code.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Iterable
from typing import Any, Literal

from pydantic import BaseModel, Field

#: which joints get the predicted torque / hard-mode stiffness added to their command
TorqueFeedforward = Literal["none", "right", "both"]


class DriveSettings(BaseModel):
    """Run-time shaping of a policy's predicted angles into joint targets.

    Attributes:
        velocity_feedforward: Lead each target by D/(K·Δt) × its change, so a moving joint
            does not settle D·v/K behind it (on by default; see :class:`policy.infer.PolicySource`).
        temporal_ensemble: Average a multi-step joint head's overlapping predictions, the one
            made k steps ago weighted exp(−m·k) (temporal ensembling: m > 0 the newest most,
            m < 0 the oldest most, as ACT does); None: the newest alone.
        torque_feedforward: Add the predicted torque / K_hard at the joints training did not
            compensate: the right arm's (``right``), every arm's (``both``) or none.
    """

    velocity_feedforward: bool = True
    temporal_ensemble: float | None = Field(default=None, allow_inf_nan=False)
    torque_feedforward: TorqueFeedforward = "none"

    def drive_options(self) -> dict[str, Any]:
        """These settings as :meth:`policy.infer.PolicySource.from_checkpoint` keywords."""
        return {name: getattr(self, name) for name in DriveSettings.model_fields}

    def drive_settings(self) -> "DriveSettings":
        """These settings alone (of a model that inherits them), for a report."""
        return DriveSettings(**self.drive_options())

    @property
    def shaped(self) -> bool:
        """Whether anything beyond the default (velocity feed-forward only) is switched on."""
        return self.temporal_ensemble is not None or self.torque_feedforward != "none" or not self.velocity_feedforward


def add_drive_arguments(parser: argparse.ArgumentParser) -> None:
    """``--no-feedforward``, ``--temporal-ensemble DECAY`` and ``--torque-feedforward ARMS`` (one not
    given: the checkpoint's own, :func:`drive_settings_from`)."""
    parser.add_argument("--no-feedforward", action="store_true",
                        help="command the predicted angles as they are, without the velocity feed-forward "
                             "that keeps a moving joint from lagging its target")
    parser.add_argument("--temporal-ensemble", type=float, default=None, metavar="DECAY",
                        help="average the overlapping predictions of a multi-step joint head (temporal "
                             "ensembling): the one made k steps ago weighs exp(-DECAY*k); 0 = equal weights, "
                             "negative = the oldest most (as ACT)")
    parser.add_argument("--torque-feedforward", choices=("none", "right", "both"), default=None,
                        help="add the predicted torque / hard-mode stiffness to the command at the joints "
                             "training did not compensate: the right arm's (right) or both arms' (both); "
                             "default none. A drive option not given is taken from the checkpoint's metadata "
                             "where it names one (the shipped policy: --torque-feedforward right)")


def drive_options_given(args: argparse.Namespace) -> dict[str, Any]:
    """The drive settings the command line gave (field → value); the others are left to the checkpoint."""
    given: dict[str, Any] = {}
    if args.no_feedforward:
        given["velocity_feedforward"] = False
    if args.temporal_ensemble is not None:
        if not math.isfinite(args.temporal_ensemble):
            raise ValueError(f"--temporal-ensemble: the decay must be a finite number, got {args.temporal_ensemble}")
        given["temporal_ensemble"] = args.temporal_ensemble
    if args.torque_feedforward is not None:
        given["torque_feedforward"] = args.torque_feedforward
    return given


def drive_settings_from(args: argparse.Namespace | None,
                        checkpoints: Iterable[str | os.PathLike] = ()) -> DriveSettings:
    """The drive: each option given on the command line, and for the others what the checkpoints'
    metadata name (their ``drive``; the defaults where they name none). Several checkpoints (an
    ensemble) must name the same for every option not given. ``args`` None: no option given (the
    checkpoints' own drive).

    Raises:
        ValueError: a bad option value (named), or checkpoints that name different values for an
            option not given.
        CheckpointError: A checkpoint cannot be read.
    """
    given = drive_options_given(args) if args is not None else {}
    left = [name for name in DriveSettings.model_fields if name not in given]
    paths = list(checkpoints)
    if not left or not paths:
        return DriveSettings(**given)
    from policy.checkpoint import load_checkpoint

    named = {str(path): load_checkpoint(path).metadata.drive or DriveSettings() for path in paths}
    for name in left:
        values = {str(path): getattr(drive, name) for path, drive in named.items()}
        if len(set(values.values())) > 1:
            listed = "; ".join(f"{path}: {value}" for path, value in values.items())
            raise ValueError(f"the checkpoints name different drives ({name}: {listed}): give "
                             f"{_OPTION[name]} on the command line")
    first = next(iter(named.values()))
    return DriveSettings(**{**{name: getattr(first, name) for name in left}, **given})


#: the command-line option of each drive setting
_OPTION = {"velocity_feedforward": "--no-feedforward", "temporal_ensemble": "--temporal-ensemble",
           "torque_feedforward": "--torque-feedforward"}


def check_drivable(settings: DriveSettings, checkpoints: Iterable[str | os.PathLike]) -> None:
    """Refuse, before anything runs, settings a checkpoint cannot be driven with.

    Raises:
        ValueError: temporal ensembling asked of a policy that predicts one step.
        CheckpointError: A checkpoint cannot be read.
    """
    if settings.temporal_ensemble is None:
        return
    from policy.checkpoint import load_checkpoint

    for path in checkpoints:
        horizon = load_checkpoint(path).metadata.model.joint_horizon
        if horizon < 2:
            raise ValueError(f"--temporal-ensemble: {path} predicts one step (joint_horizon 1); it needs a "
                             "multi-step joint head (studio train --joint-horizon H, H > 1)")
