"""``studio train --model sknet|baseline [--epochs N] [--data DIR] [--episodes ID ...] --out RUN_DIR``.

A thin entry point over :func:`policy.train.train`: parses the selection, shows a progress
bar on a terminal (epochs, losses, ETA), and ends with where the best checkpoint is.
"""

from __future__ import annotations

import argparse
import json

from pydantic import ValidationError

from policy.config import DEFAULT_EPOCHS, TrainConfig
from policy.data import Augmentation, EpisodeSelection
from policy.drive import DriveSettings
from policy.exceptions import PolicyError
from policy.model.config import ModelConfig
from policy.model.sarnn import LossWeights
from studio.commands.errors import CommandError
from studio.commands.options import add_drive_arguments, comma_separated, drive_options_given, drive_settings_from


def register(parser: argparse.ArgumentParser) -> None:
    defaults = TrainConfig()
    parser.add_argument("--model", choices=["sknet", "baseline"], default="sknet",
                        help="sknet: the paper's model (SKNet proprioceptive attention); baseline: EIPL's SARNN")
    parser.add_argument("--out", required=True, metavar="RUN_DIR",
                        help="run folder: config.json, log.jsonl, best.pt, last.pt, epoch_NNNN.pt snapshots")
    parser.add_argument("--epochs", type=int, default=DEFAULT_EPOCHS, metavar="N",
                        help=f"epochs (default {DEFAULT_EPOCHS}; with --resume: the new total)")
    parser.add_argument("--data", default=defaults.data_dir, metavar="DIR",
                        help=f"episode data folder (default: {defaults.data_dir}/)")
    parser.add_argument("--episodes", nargs="+", metavar="ID",
                        help="episode ids to use (space- or comma-separated; default: every live episode "
                             "not labelled failed). Those labelled split=validation validate")
    parser.add_argument("--validation-episodes", nargs="+", default=[], metavar="ID",
                        help="more episodes to validate on")
    parser.add_argument("--success-only", action="store_true", help="only episodes labelled successful")
    parser.add_argument("--tag", action="append", default=[], metavar="TAG",
                        help="only episodes with this tag (repeatable: all must match)")
    parser.add_argument("--source", metavar="SOURCE", help="only episodes from this source (scripted, gizmo, ...)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pt")
    parser.add_argument("--seed", type=int, default=defaults.seed,
                        help="seeds initialisation, shuffling and augmentation (default 0)")
    parser.add_argument("--batch-size", type=int, default=defaults.batch_size, metavar="B",
                        help=f"sequences per optimiser step (default {defaults.batch_size})")
    parser.add_argument("--lr", type=float, default=defaults.learning_rate,
                        help=f"Adam learning rate (default {defaults.learning_rate:g})")
    parser.add_argument("--lr-schedule", choices=("cosine", "constant"), default=defaults.lr_schedule,
                        help="cosine: the learning rate falls to "
                             f"{defaults.lr_final_fraction:g}× by the last epoch (default); constant: it stays")
    parser.add_argument("--validate-every", type=int, default=defaults.validate_every, metavar="N",
                        help=f"validation loss every N epochs and at the last (default {defaults.validate_every})")
    parser.add_argument("--snapshot-every", type=int, default=defaults.snapshot_every, metavar="N",
                        help="also keep RUN_DIR/epoch_NNNN.pt every N epochs, to pick one by "
                             f"`studio eval` (default {defaults.snapshot_every}; 0: only best.pt and last.pt)")
    parser.add_argument("--threads", type=int, default=None,
                        help="CPU threads (default: the faster of 1 and all cores, measured while training)")
    parser.add_argument("--no-bf16", action="store_true", help="keep the convolutions in float32")
    weights = LossWeights()
    parser.add_argument("--image-loss", type=float, default=weights.image, metavar="W",
                        help=f"weight of the image term of E (default {weights.image:g})")
    parser.add_argument("--angle-loss", type=float, default=weights.angle, metavar="W",
                        help=f"weight of the joint-angle half of the joint term (default {weights.angle:g})")
    parser.add_argument("--torque-loss", type=float, default=weights.torque, metavar="W",
                        help=f"weight of the torque half of the joint term (default {weights.torque:g})")
    parser.add_argument("--attention-loss", type=float, default=weights.attention, metavar="W",
                        help=f"weight of the attention term E_a (default {weights.attention:g})")
    parser.add_argument("--angle-channel-weights", type=comma_separated(float, "numbers"), default=None,
                        metavar="W,W,..",
                        help="relative weight of each angle channel in the angle term (left joints 1–7, then "
                             "right; rescaled to mean 1), e.g. more on the joints that move the palm most "
                             "(default: all alike)")
    parser.add_argument("--relabel-gain", type=float, default=defaults.relabel_correction_gain, metavar="G",
                        help="relabelled rollouts (studio dagger) are pulled back to the demonstrated path G "
                             "times as strongly as the demonstrator's own next step would (default 1)")
    parser.add_argument("--palm-loss", type=float, default=weights.palm, metavar="W",
                        help="weight of the palms' position error in cm² (the angle error mapped through each "
                             "target pose's palm Jacobian; ~0.01 weighs like the angle term; default 0: off)")
    parser.add_argument("--placement-loss", type=float, default=weights.placement, metavar="W",
                        help="weight of a readout of the LSTM state asked where the mannequin lies (cm², from "
                             "each episode's metadata; trained beside the model, not part of the policy; "
                             "0.01 × the ~9 of a readout that ignores the state is about a fine-tuning run's "
                             "total loss; default 0: off)")
    parser.add_argument("--joint-head", choices=("absolute", "change", "velocity"),
                        default=defaults.model.joint_prediction,
                        help="what the joint head predicts: J(t+1) itself, its change from J(t), or the change "
                             f"beyond the last step's velocity (default {defaults.model.joint_prediction})")
    parser.add_argument("--compensation", choices=("paper", "all"), default=defaults.compensation,
                        help="joints whose angle gets += torque / K_hard: paper = left j1, j4, j6; all = both "
                             f"arms (default {defaults.compensation})")
    augmentation = Augmentation()
    parser.add_argument("--joint-noise", type=float, default=augmentation.joint_noise_std, metavar="STD",
                        help=f"per-step noise on normalised J inputs (default {augmentation.joint_noise_std:g})")
    parser.add_argument("--angle-drift", type=float, default=augmentation.angle_drift_std, metavar="STD",
                        help="slow offset on normalised angle inputs that the model learns to steer back from "
                             f"(default {augmentation.angle_drift_std:g}; 0: off)")
    parser.add_argument("--joint-horizon", type=int, default=ModelConfig().joint_horizon, metavar="H",
                        help="the joint head predicts J(t+1) … J(t+H) (action chunks; the first is commanded, "
                             f"the rest are auxiliary targets; default {ModelConfig().joint_horizon})")
    parser.add_argument("--attention-temperature", type=float, default=ModelConfig().temperature, metavar="T",
                        help="spatial softmax temperature: the attention-point features are divided by it "
                             f"(default {ModelConfig().temperature:g}; smaller is sharper)")
    parser.add_argument("--attention-points", type=int, default=ModelConfig().attention_points, metavar="K",
                        help=f"attention points per image (default {ModelConfig().attention_points}, the paper's)")
    parser.add_argument("--joint-input-mix", type=float, default=defaults.joint_input_mix, metavar="ALPHA",
                        help="the LSTM reads ALPHA × the recorded J + (1 − ALPHA) × its own previous "
                             f"prediction (EIPL's input_param; default {defaults.joint_input_mix:g}: teacher forcing)")
    parser.add_argument("--right-point-norm", action="store_true",
                        help="standardise the right-image attention points before the LSTM (mean and spread of "
                             "the training sequences' clean first right images, refitted every epoch)")
    parser.add_argument("--init", metavar="CHECKPOINT", default=None,
                        help="start from this checkpoint's weights and normalisation bounds, e.g. to fine-tune on "
                             "relabelled rollouts (studio dagger); its architecture replaces the model options")
    parser.add_argument("--anchor-weight", type=float, default=0.0, metavar="W",
                        help="with --init: add W × Σ(θ − θ_init)² to the training loss, holding the weights near "
                             "the start checkpoint's (L2-SP) so a fine-tune on new data keeps what it learnt "
                             "elsewhere (default 0: no pull)")
    parser.add_argument("--right-dx-noise-cm", type=float, default=0.0, metavar="CM",
                        help="shift the initial right image's attention points per sequence as a mannequin displaced "
                             "N(0, CM) cm along the body would move them, targets unchanged, so the policy reads the "
                             "placement from the left image (default 0: off)")
    add_drive_arguments(parser.add_argument_group(
        "the drive the checkpoints name",
        "how studio eval and studio dagger drive the trained policy where not told (each option not given: "
        "the --init checkpoint's, else the default), e.g. --torque-feedforward right for a fine-tune on "
        "rollouts driven with the torque lead"))
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    parser.set_defaults(func=_train)


def _ids(values: list[str] | None, option: str) -> tuple[str, ...] | None:
    """``["a,b", "c"]`` → ``("a", "b", "c")``; None stays None (the option was not given)."""
    if values is None:
        return None
    ids = tuple(v.strip() for value in values for v in value.split(",") if v.strip())
    if values and not ids:
        raise CommandError(f"{option} needs at least one episode id")
    return ids


def _named_drive(args: argparse.Namespace) -> DriveSettings | None:
    """The drive the checkpoints are to name: the options given over the --init checkpoint's;
    None (the start's) when none is given."""
    try:
        if not drive_options_given(args):
            return None
        if args.resume:
            raise CommandError("a resumed run keeps the drive it names: give drive options to a new run")
        return drive_settings_from(args, [args.init] if args.init else [])
    except (ValueError, PolicyError) as exc:
        raise CommandError(str(exc)) from None


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The :class:`TrainConfig` the command line asks for."""
    drive = _named_drive(args)
    try:
        return TrainConfig(
            model=ModelConfig(kind=args.model, joint_prediction=args.joint_head, joint_horizon=args.joint_horizon,
                              temperature=args.attention_temperature, attention_points=args.attention_points,
                              right_point_norm=args.right_point_norm),
            data_dir=args.data,
            selection=EpisodeSelection(ids=_ids(args.episodes, "--episodes"),
                                       validation_ids=_ids(args.validation_episodes, "--validation-episodes"),
                                       success_only=args.success_only, tags=tuple(args.tag), source=args.source),
            epochs=args.epochs, batch_size=args.batch_size, learning_rate=args.lr, lr_schedule=args.lr_schedule,
            joint_input_mix=args.joint_input_mix, relabel_correction_gain=args.relabel_gain,
            validate_every=args.validate_every, snapshot_every=args.snapshot_every, seed=args.seed,
            threads=args.threads, init_checkpoint=args.init, anchor_weight=args.anchor_weight, drive=drive,
            bf16_convolutions=not args.no_bf16, compensation=args.compensation,
            augmentation=Augmentation(joint_noise_std=args.joint_noise, angle_drift_std=args.angle_drift,
                                      right_dx_noise_cm=args.right_dx_noise_cm),
            loss_weights=LossWeights(image=args.image_loss, angle=args.angle_loss, torque=args.torque_loss,
                                     attention=args.attention_loss,
                                     angle_channels=args.angle_channel_weights, palm=args.palm_loss,
                                     placement=args.placement_loss))
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        message = first["msg"].removeprefix("Value error, ")
        raise CommandError(f"invalid setting {where}: {message}" if where else f"invalid settings: {message}") from exc


def _train(args: argparse.Namespace) -> int:
    from policy.train import read_log, train
    from studio.episodes import EpisodeLibraryError
    from studio.progress import bar
    from studio.recording import RecordingError

    config = config_from_args(args)
    done = len(read_log(args.out)) if args.resume else 0
    progress = bar(config.epochs, desc=f"train {config.model.kind}", json_output=args.json, unit="epoch")
    progress.update(min(done, config.epochs))

    def on_epoch(row) -> None:
        progress.update(1)
        postfix = {"loss": f"{row.train_loss:.4f}"}
        if row.validation_loss is not None:
            postfix["val"] = f"{row.validation_loss:.4f}"
        progress.set_postfix(postfix, refresh=False)

    try:
        result = train(config, args.out, resume=args.resume, on_epoch=on_epoch)
    except (PolicyError, EpisodeLibraryError, RecordingError) as exc:
        raise CommandError(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from exc
    finally:
        progress.close()
    summary = {"run_dir": str(result.run_dir), "best_checkpoint": str(result.best_checkpoint),
               "last_checkpoint": str(result.last_checkpoint), "epochs": result.epochs,
               "best_epoch": result.best_epoch, "best_validation_loss": result.best_validation_loss}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"trained {config.model.kind} for {result.epochs} epochs; best validation loss "
              f"{result.best_validation_loss:.5f} at epoch {result.best_epoch}: {result.best_checkpoint}")
    return 0
