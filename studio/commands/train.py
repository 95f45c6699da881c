"""``studio train [--model sknet|baseline] [--epochs N] [--data DIR] [--episodes ID ...] [--imitate all|operator]
--out RUN_DIR [--config FILE] [--set PATH=VALUE ...] [--json | --progress-jsonl]``.

A thin entry point over :func:`policy.train.train`. The user options are a handful; every other
knob is a field of :class:`policy.config.TrainConfig`, set from a ``--config`` file (YAML or JSON,
nested as the model is) and ``--set PATH=VALUE`` overrides (``--set learning_rate=0.0005 --set
model.temperature=0.05``) and listed, with its type, default and description, by
``--list-settings``. Precedence, lowest first: the config's defaults; the ``--init`` checkpoint's
drive (each drive setting not given); ``--config``; ``--set``; the user options. The ``--init``
checkpoint's architecture and compensation replace whatever was given (its weights and bounds
carry them). Shows a progress bar on a terminal (epochs, losses, ETA) and ends with where the best
checkpoint is; ``--progress-jsonl`` prints the same as JSON lines for a job runner (:mod:`studio.jobs`).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from typing import Any

from policy.config import CONFIG_FILE, TrainConfig
from studio.commands.exceptions import CommandError
from studio.commands.options import seed_number
from studio.commands.settings import (
    check_path,
    format_settings,
    leaf_paths,
    parse_assignment,
    put,
    read_config_file,
    settings,
    validated,
)

LIST_HINT = "studio train --list-settings"


def register(parser: argparse.ArgumentParser) -> None:
    defaults = TrainConfig()
    parser.add_argument("--data", metavar="DIR", help=f"episode data folder (default: {defaults.data_dir}/)")
    parser.add_argument("--episodes", nargs="+", metavar="ID",
                        help="episode ids to use (space- or comma-separated; default: every live episode "
                             "not labelled failed). Those labelled split=validation validate; split=test is held out")
    parser.add_argument("--validation-episodes", nargs="+", metavar="ID", help="more episodes to validate on")
    parser.add_argument("--success-only", action="store_true", help="only episodes labelled successful")
    parser.add_argument("--tag", action="append", metavar="TAG",
                        help="only episodes with this tag (repeatable: all must match)")
    parser.add_argument("--source", metavar="SOURCE", help="only episodes from this source (scripted, gizmo, ...)")
    parser.add_argument("--model", choices=["sknet", "baseline"],
                        help="sknet: the paper's model (SKNet proprioceptive attention); baseline: EIPL's SARNN "
                             f"(default {defaults.model.kind})")
    parser.add_argument("--init", metavar="CHECKPOINT",
                        help="start from this checkpoint's weights and normalisation bounds, e.g. to fine-tune on "
                             "relabelled rollouts (studio dagger); its architecture and compensation replace "
                             "the model settings, and its drive is named for each drive setting not given")
    parser.add_argument("--imitate", choices=["all", "operator"],
                        help="which steps to learn from: all, or operator (HG-DAgger: a rollout's steps an "
                             "operator drove after taking over; the policy's own steps are not imitated), e.g. "
                             f"--init CKPT --tag takeover --imitate operator (default {defaults.imitate})")
    parser.add_argument("--epochs", type=int, metavar="N",
                        help=f"epochs (default {defaults.epochs}; with --resume: the new total)")
    parser.add_argument("--seed", type=seed_number, metavar="N", help=f"seeds initialisation, shuffling and augmentation "
                                                 f"(default {defaults.seed})")
    parser.add_argument("--out", metavar="RUN_DIR",
                        help="run folder: config.json, log.jsonl, best.pt, last.pt, epoch_NNNN.pt snapshots")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its last.pt, with the settings it was started with")
    parser.add_argument("--device", default="auto", metavar="auto|cpu|cuda",
                        help="where to train: auto (a GPU where PyTorch sees one, else the CPU), cpu, cuda or "
                             "cuda:K; on a GPU with bfloat16 the forward pass runs under bf16 autocast. Not a "
                             "setting of the run: resume on any device, and its checkpoints drive on any "
                             "(default auto)")
    parser.add_argument("--threads", type=int, metavar="N",
                        help="CPU threads (default: the faster of 1 and all cores, measured while training)")
    parser.add_argument("--config", metavar="FILE",
                        help="settings file (YAML, or JSON for *.json) of TrainConfig fields, nested as "
                             "--list-settings names them; a run's config.json is one")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", dest="overrides",
                        help="set one setting by its dotted path, over --config (repeatable; the value is read "
                             "as JSON where it parses, else as text): --set learning_rate=0.0005 "
                             "--set model.temperature=0.05 --set 'loss_weights.angle_channels=[6,1.5,...]'")
    parser.add_argument("--list-settings", action="store_true",
                        help="print every setting (dotted path, type, default, what it does) and exit")
    parser.add_argument("--json", action="store_true",
                        help="print the result (with --list-settings: the settings) as JSON")
    parser.add_argument("--progress-jsonl", action="store_true",
                        help="print one JSON object a line on stdout as training goes, for a job runner: "
                             '{"type": "progress", "epoch", "epochs", "step", "steps", "elapsed_s", "eta_s"} '
                             'after optimiser steps, {"type": "epoch", ...} with each log.jsonl row, '
                             '{"type": "result", ...} (what --json prints) at the end')
    parser.epilog = (f"Every other knob (learning rate, loss weights, augmentation, the model's shape, the drive "
                     f"the checkpoints name, ...) is one of the {len(settings(TrainConfig))} settings: "
                     "--list-settings prints them, --config FILE and --set PATH=VALUE set them.")
    parser.set_defaults(func=_train)


def _ids(values: list[str] | None, option: str) -> list[str] | None:
    """``["a,b", "c"]`` → ``["a", "b", "c"]``; None stays None (the option was not given)."""
    if values is None:
        return None
    ids = list(v.strip() for value in values for v in value.split(",") if v.strip())
    if values and not ids:
        raise CommandError(f"{option} needs at least one episode id")
    return ids


#: the settings the user options set, over --config and --set: dotted path → (option, its value
#: from the parsed arguments; None: not given)
USER_SETTINGS: dict[str, tuple[str, Callable[[argparse.Namespace], Any]]] = {
    "data_dir": ("--data", lambda a: a.data),
    "model.kind": ("--model", lambda a: a.model),
    "init_checkpoint": ("--init", lambda a: a.init),
    "epochs": ("--epochs", lambda a: a.epochs),
    "imitate": ("--imitate", lambda a: a.imitate),
    "seed": ("--seed", lambda a: a.seed),
    "threads": ("--threads", lambda a: a.threads),
    "selection.ids": ("--episodes", lambda a: _ids(a.episodes, "--episodes")),
    "selection.validation_ids": ("--validation-episodes",
                                 lambda a: _ids(a.validation_episodes, "--validation-episodes")),
    "selection.success_only": ("--success-only", lambda a: True if a.success_only else None),
    "selection.tags": ("--tag", lambda a: list(a.tag) if a.tag else None),
    "selection.source": ("--source", lambda a: a.source),
}


def _with_init(data: dict, init: str) -> None:
    """What the ``--init`` checkpoint decides: its architecture and compensation (its weights and
    bounds carry them; :func:`policy.train.train` holds to them too), and each drive setting that
    ``--config`` / ``--set`` did not give."""
    from policy.checkpoint import load_checkpoint
    from policy.drive import DriveSettings
    from policy.exceptions import PolicyError

    try:
        start = load_checkpoint(init).metadata
    except PolicyError as exc:
        raise CommandError(f"--init {init}: {exc}") from exc
    data["model"] = start.model.model_dump(mode="json")
    data["compensation"] = start.train_config.compensation
    drive = data.get("drive")
    if isinstance(drive, dict) and drive:
        named = (start.drive or DriveSettings()).model_dump(mode="json")
        data["drive"] = {**named, **drive}


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The :class:`TrainConfig` the command line asks for (for a new run)."""
    data: dict = {}
    sources: dict[str, str] = {}
    if args.config:
        data = read_config_file(args.config)
        sources.update((path, f"--config {args.config}") for path in leaf_paths(data))
    for text in args.overrides:
        path, value = parse_assignment(text)
        check_path(TrainConfig, path, f"--set {text}", LIST_HINT)
        put(data, path, value)
        sources[path] = f"--set {text}"
    for path, (option, value_of) in USER_SETTINGS.items():
        value = value_of(args)
        if value is not None:
            put(data, path, value)
            sources[path] = option
    if isinstance(data.get("init_checkpoint"), str):
        _with_init(data, data["init_checkpoint"])
        sources.update(model=f"--init {data['init_checkpoint']}", compensation=f"--init {data['init_checkpoint']}")
    return validated(TrainConfig, data, sources, LIST_HINT)


def _saved_config(run_dir: str | None) -> TrainConfig | None:
    """The settings the run in ``run_dir`` was started with (its config.json); None if unreadable."""
    from pathlib import Path

    from pydantic import ValidationError

    try:
        return TrainConfig.model_validate_json((Path(run_dir) / CONFIG_FILE).read_text())
    except (OSError, ValidationError, TypeError):
        return None


def _same_data(args: argparse.Namespace, saved: TrainConfig | None) -> bool:
    """``--data`` names the folder the run was started on (``saved``, its settings), or is not given."""
    from pathlib import Path

    return args.data is None or (saved is not None and Path(saved.data_dir).resolve() == Path(args.data).resolve())


def _list_settings(args: argparse.Namespace) -> int:
    defaults = TrainConfig()
    options = {path: option for path, (option, _) in USER_SETTINGS.items()}
    if args.json:
        rows = [{**row.model_dump(), **({"option": options[row.path]} if row.path in options else {})}
                for row in settings(TrainConfig, defaults)]
        print(json.dumps(rows, indent=1))
    else:
        print(format_settings(TrainConfig, defaults, {path: f"also {option}" for path, option in options.items()}))
    return 0


def _train(args: argparse.Namespace) -> int:
    if args.list_settings:
        return _list_settings(args)
    if not args.out:
        raise CommandError("--out RUN_DIR is required (the run folder)")
    if args.json and args.progress_jsonl:
        raise CommandError("give one of --json (one summary document) and --progress-jsonl (a line as it goes)")
    from policy import distributed
    from policy.exceptions import PolicyError
    from policy.train import read_log, train
    from studio.episodes import EpisodeLibraryError
    from studio.core.progress import ProgressLines, bar
    from studio.recording import RecordingError

    if args.resume:
        # everything but the epoch total is the run's own (its config.json): an option that would change
        # it is refused rather than silently dropped
        saved = _saved_config(args.out)
        given = [flag for flag, value in (("--config", args.config), ("--set", args.overrides),
                                          ("--imitate", args.imitate), ("--model", args.model), ("--init", args.init),
                                          ("--data", args.data if not _same_data(args, saved) else None),
                                          ("--episodes", args.episodes),
                                          ("--validation-episodes", args.validation_episodes),
                                          ("--success-only", args.success_only), ("--tag", args.tag),
                                          ("--source", args.source), ("--seed", args.seed))
                 if value is not None and value is not False and value != []]
        if given:
            raise CommandError(f"a resumed run keeps the drive it names, its data, model and the rest of the "
                               f"settings it was started with (its config.json); {', '.join(given)} would change "
                               f"them: give "
                               f"{'it' if len(given) == 1 else 'them'} to a new run (only --epochs changes on a resume)")
        # only the epoch total is taken on a resume (policy.train.train); the rest is the run's
        config = TrainConfig(epochs=args.epochs) if args.epochs is not None else TrainConfig()
        kind = saved.model.kind if saved is not None else config.model.kind
        done = len(read_log(args.out))
        if args.epochs is not None and args.epochs < done:
            raise CommandError(f"--epochs {args.epochs}: the run in {args.out} has trained {done} epochs already "
                               "(--epochs is the new total: give a larger one to go on)")
    else:
        config = config_from_args(args)
        kind = config.model.kind
        done = 0
    from policy.device import resolve_device

    try:
        device = resolve_device(args.device, local_rank=distributed.local_rank())
    except ValueError as exc:  # DeviceUnavailable is a PolicyError, not a ValueError
        raise CommandError(f"--device: {exc}") from exc
    except PolicyError as exc:
        raise CommandError(str(exc)) from exc
    try:  # under torchrun: one of several data-parallel processes (policy.distributed)
        ranks = distributed.from_env(device)
    except (RuntimeError, ValueError) as exc:
        raise CommandError(f"cannot join the other training processes: {str(exc).splitlines()[0]}") from exc
    if not ranks.main:
        return _train_quietly(config, args, ranks, train, (PolicyError, EpisodeLibraryError, RecordingError),
                              device)
    progress = bar(config.epochs, desc=f"train {kind}", json_output=args.json or args.progress_jsonl, unit="epoch")
    progress.update(min(done, config.epochs))
    lines = ProgressLines() if args.progress_jsonl else None
    epochs_done = [done]  # the epochs the run has finished, this session's included

    def on_step(step: int, steps: int) -> None:
        epoch = epochs_done[0] + 1
        lines.progress((epoch - 1) * steps + step, config.epochs * steps, force=step == steps,
                       epoch=epoch, epochs=config.epochs, step=step, steps=steps)

    def on_epoch(row) -> None:
        epochs_done[0] = row.epoch
        progress.update(1)
        postfix = {"loss": f"{row.train_loss:.4f}"}
        if row.validation_loss is not None:
            postfix["val"] = f"{row.validation_loss:.4f}"
        progress.set_postfix(postfix, refresh=False)
        if lines is not None:
            lines.emit("epoch", **json.loads(row.model_dump_json()))

    try:
        result = train(config, args.out, resume=args.resume, on_epoch=on_epoch,
                       on_step=on_step if lines is not None else None, ranks=ranks, device=device)
    except (PolicyError, EpisodeLibraryError, RecordingError) as exc:
        raise CommandError(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from exc
    finally:
        progress.close()
        distributed.finish(ranks)
    summary = {"run_dir": str(result.run_dir), "best_checkpoint": str(result.best_checkpoint),
               "last_checkpoint": str(result.last_checkpoint), "epochs": result.epochs,
               "best_epoch": result.best_epoch, "best_validation_loss": result.best_validation_loss,
               "validation_source": result.validation_source, "device": str(device)}
    if lines is not None:
        lines.emit("result", **summary)
    elif args.json:
        print(json.dumps(summary))
    else:
        which = ("validation loss" if result.validation_source == "validation"
                 else "training loss (no validation episodes: label some split=validation)")
        print(f"trained {kind} for {result.epochs} epochs; best {which} "
              f"{result.best_validation_loss:.5f} at epoch {result.best_epoch}: {result.best_checkpoint}")
    return 0


def _train_quietly(config: TrainConfig, args: argparse.Namespace, ranks, train, errors: tuple, device) -> int:
    """A data-parallel process other than rank 0: it trains its share and prints nothing (rank 0 reports)."""
    from policy import distributed

    try:
        train(config, args.out, resume=args.resume, ranks=ranks, device=device)
    except errors as exc:
        raise CommandError(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from exc
    finally:
        distributed.finish(ranks)
    return 0
