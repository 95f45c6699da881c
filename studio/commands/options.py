"""Argument helpers shared by several commands: comma-separated lists, bed heights, the data folder,
and the option groups that map onto a domain settings model: drive (:class:`policy.drive.DriveSettings`),
scenes (:class:`studio.evaluation.scenes.SceneDraw`), noise (:class:`studio.teleop.perturbed.NoiseSettings`),
and trials files (:func:`studio.evaluation.trials.read_trials`).

The domain modules keep the models and plain functions of values; parsing stays here.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from studio.commands.exceptions import CommandError, one_line

if TYPE_CHECKING:  # the library, the world and the policy load only for the commands that use them
    from policy.drive import DriveSettings
    from studio.episodes.library import EpisodeLibrary


def comma_separated(convert, what: str):
    """An argparse ``type`` for ``A,B,C``: a tuple of ``convert(item)`` (blank items skipped);
    anything ``convert`` rejects is a usage error naming ``what`` was expected."""

    def parse(text: str) -> tuple:
        try:
            return tuple(convert(v) for v in text.split(",") if v.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {what}, got {text!r}") from None

    return parse


#: the largest seed: numpy's generators take 0 .. 2**32 - 1, and the episode index stores it
SEED_MAX = 2**32 - 1


def seed_number(text: str) -> int:
    """An argparse ``type`` for ``--seed``: a whole number from 0 to :data:`SEED_MAX` (a larger one
    would be written into an episode and then fail every read of the library's index)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a seed is a whole number from 0 to {SEED_MAX}, got {text!r}") from None
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"a seed is a whole number from 0 to {SEED_MAX}, got {text}")
    return value


def open_library(data_dir: str, command: str = "episodes", create: bool = False) -> EpisodeLibrary:
    """Open (and recover) the data folder, printing its warnings and recoveries on stderr."""
    from studio.episodes.exceptions import EpisodeLibraryError
    from studio.episodes.library import EpisodeLibrary

    try:
        library = EpisodeLibrary(data_dir, create=create)
    except EpisodeLibraryError as exc:
        raise CommandError(str(exc)) from exc
    except OSError as exc:
        raise CommandError(f"cannot open data folder {data_dir}: {exc.strerror or exc}") from exc
    for line in library.notices:
        print(f"studio {command}: {line}", file=sys.stderr)
    for line in library.warnings:
        print(f"studio {command}: warning: {line}", file=sys.stderr)
    return library


def parse_bed_heights(text: str) -> list[float]:
    """``--bed-heights 59,65,71`` as checked heights in cm; anything else is a CommandError."""
    from studio.sim.exceptions import InvalidSetting
    from studio.sim.world import check_bed_height

    try:
        heights = [float(v) for v in text.split(",") if v.strip()]
        if not heights:
            raise ValueError("no heights given")
        return [check_bed_height(h) for h in heights]
    except (ValueError, InvalidSetting) as exc:
        raise CommandError(f"--bed-heights {text!r}: {one_line(exc)}") from exc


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


#: the command-line option of each drive setting
DRIVE_OPTION_NAMES = {"velocity_feedforward": "--no-feedforward", "temporal_ensemble": "--temporal-ensemble",
                      "torque_feedforward": "--torque-feedforward"}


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
    metadata name (:func:`policy.checkpoint.checkpoint_drive`). ``args`` None: no option given (the
    checkpoints' own drive).

    Raises:
        ValueError: a bad option value (named), or checkpoints that name different values for an
            option not given (the message names the option that settles it).
        CheckpointError: A checkpoint cannot be read.
    """
    from policy.checkpoint import checkpoint_drive
    from policy.exceptions import DisagreeingDrives

    given = drive_options_given(args) if args is not None else {}
    try:
        return checkpoint_drive(checkpoints, given)
    except DisagreeingDrives as exc:
        raise ValueError(f"{exc}: give {DRIVE_OPTION_NAMES[exc.setting]} on the command line") from None


def add_scene_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--placement-cm``, ``--min-along-cm`` and ``--along-side`` (``what``: "scenes" or "trials")."""
    from typing import get_args

    from studio.evaluation.scenes import MAX_ALONG_SHARE, AlongSide
    from studio.sim.world import MAX_PLACEMENT_XY_M, PLACEMENT_XY_M

    parser.add_argument("--placement-cm", type=float, default=PLACEMENT_XY_M * 100, metavar="CM",
                        help="the mannequin lies displaced up to ±CM along and across the bed "
                             f"(default {PLACEMENT_XY_M * 100:g}; at most {MAX_PLACEMENT_XY_M * 100:g})")
    parser.add_argument("--min-along-cm", type=float, default=0.0, metavar="CM",
                        help=f"only {what} with the mannequin at least CM along the body off nominal: each "
                             f"height's first draws that are (default 0: every draw; at most {MAX_ALONG_SHARE:g} of "
                             "--placement-cm)")
    parser.add_argument("--along-side", choices=get_args(AlongSide), default="either",
                        help=f"the {what} lie --min-along-cm or more toward the bed's head end (head), toward its "
                             "foot end (feet) or either way (default); head/feet keep that side even at 0")


def scene_options(args: argparse.Namespace) -> dict:
    """The parsed scene options as :class:`~studio.evaluation.scenes.SceneDraw` fields (metres); the
    placement's range is checked here, in the option's own centimetres."""
    from studio.evaluation.scenes import MAX_PLACEMENT_XY_M

    most_cm = MAX_PLACEMENT_XY_M * 100
    if not 0.0 <= args.placement_cm <= most_cm:  # also refuses nan
        raise CommandError(f"--placement-cm must be within 0-{most_cm:g} cm, got {args.placement_cm:g}")
    return {"placement_xy_m": args.placement_cm / 100, "min_along_body_m": args.min_along_cm / 100,
            "along_side": args.along_side}


#: the CLI option each SceneDraw field comes from (for validation messages)
SCENE_OPTION_NAMES = {"placement_xy_m": "--placement-cm", "min_along_body_m": "--min-along-cm",
                      "along_side": "--along-side"}


def add_noise_arguments(parser: argparse.ArgumentParser, pushed: str, why: str) -> None:
    """``--noise-rad`` and ``--noise-tau-s`` for a command that pushes ``pushed`` (help text: what
    is pushed, e.g. "every trial", and ``why``)."""
    from studio.teleop.perturbed import MAX_NOISE_RAD, MAX_NOISE_TAU_S, NoiseSettings

    defaults = NoiseSettings()
    parser.add_argument("--noise-rad", type=float, default=defaults.noise_rad, metavar="STD",
                        help=f"push every joint target of {pushed} off by a seeded, slowly wandering "
                             "perturbation of this std (an Ornstein-Uhlenbeck process per joint; default 0: none; "
                             f"at most {MAX_NOISE_RAD:g}){why}")
    parser.add_argument("--noise-tau-s", type=float, default=defaults.noise_tau_s, metavar="TAU",
                        help=f"the perturbation's correlation time, s (with --noise-rad; default "
                             f"{defaults.noise_tau_s:g}; at most {MAX_NOISE_TAU_S:g})")


def named_trial_files(text: str) -> tuple[str, list[Path]]:
    """``NAME=FILE[,FILE..]`` (an argparse ``type``): a policy's name and its ``studio eval --trials-out``
    files (read them with :func:`studio.evaluation.trials.read_trials`)."""
    name, sep, files = text.partition("=")
    if not sep or not name or not files:
        raise argparse.ArgumentTypeError(f"expected NAME=FILE[,FILE..], got {text!r}")
    return name, [Path(f) for f in files.split(",")]
