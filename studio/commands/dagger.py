"""``studio dagger --checkpoint PATH [--data DIR] [--bed-heights 59,65,71] [--rollouts N] [--beta B]
[--placement-cm CM] [--min-along-cm CM] [--along-side SIDE] [--noise-rad STD [--noise-tau-s TAU]]
[--torque-feedforward none|right|both] [--temporal-ensemble DECAY] [--no-feedforward]``.

Records, per scene, the scripted demonstrator's episode and the policy's rollout of the same
scene with the demonstrator's joints as its training targets (see :mod:`studio.workflows.dagger`).
Then fine-tune: ``studio train --init PATH --data DIR --out RUN_DIR``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from studio.commands.exceptions import CommandError, option_error


def register(parser: argparse.ArgumentParser) -> None:
    from studio.commands.options import add_drive_arguments, add_noise_arguments, add_scene_arguments, seed_number
    from studio.episodes.library import DEFAULT_DATA_DIR
    from studio.workflows.dagger import RolloutSettings

    defaults = RolloutSettings()
    parser.add_argument("--checkpoint", type=Path, required=True, help="the policy that drives (*.pt)")
    parser.add_argument("--data", default=DEFAULT_DATA_DIR, metavar="DIR",
                        help=f"episode data folder the episodes go into (default {DEFAULT_DATA_DIR})")
    parser.add_argument("--bed-heights", default=",".join(f"{h:g}" for h in defaults.bed_heights_cm),
                        metavar="CM,CM,..", help="bed heights of the scenes (default: the training heights)")
    parser.add_argument("--rollouts", type=int, default=defaults.rollouts_per_height, metavar="N",
                        help=f"scenes per bed height (default {defaults.rollouts_per_height})")
    parser.add_argument("--beta", type=float, default=defaults.beta, metavar="B",
                        help="share of the demonstrator in the executed command, 0..1 "
                             f"(default {defaults.beta:g}; 0: the policy alone)")
    parser.add_argument("--seed", type=seed_number, default=defaults.seed, help="seeds the scenes")
    add_scene_arguments(parser, "scenes")
    add_noise_arguments(parser, "each rollout", "; DART-style noise injection, the demonstrator's episode "
                                                "recorded without it")
    add_drive_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object when done")
    parser.add_argument("--progress-jsonl", action="store_true",
                        help="print one JSON object a line on stdout as scenes end, for a job runner: "
                             '{"type": "progress", "step", "steps", "elapsed_s", "eta_s"} and {"type": "result", '
                             "...} (what --json prints) at the end")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch
    from pydantic import ValidationError

    from policy.checkpoint import check_drivable, load_checkpoint
    from policy.exceptions import PolicyError
    from studio.commands.exceptions import one_line
    from studio.commands.options import (
        SCENE_OPTION_NAMES,
        drive_settings_from,
        open_library,
        parse_bed_heights,
        scene_options,
    )
    from studio.episodes import EpisodeLibraryError
    from studio.core.progress import ProgressLines, bar
    from studio.recording.exceptions import RecordingError
    from studio.workflows.dagger import RolloutSettings, collect_rollouts, summarise

    if args.json and args.progress_jsonl:
        raise CommandError("give one of --json (one summary document) and --progress-jsonl (a line as it goes)")
    heights = parse_bed_heights(args.bed_heights)
    if not args.checkpoint.is_file():
        raise CommandError(f"no checkpoint at {args.checkpoint}")
    try:
        drive = drive_settings_from(args, [args.checkpoint])  # an option not given: the checkpoint's own
    except (PolicyError, ValueError) as exc:
        raise CommandError(one_line(exc)) from exc
    try:
        settings = RolloutSettings(bed_heights_cm=tuple(heights), rollouts_per_height=args.rollouts, beta=args.beta,
                                   seed=args.seed, **scene_options(args), noise_rad=args.noise_rad,
                                   noise_tau_s=args.noise_tau_s, **drive.model_dump())
    except ValidationError as exc:
        options = {"rollouts_per_height": "--rollouts", "beta": "--beta", **SCENE_OPTION_NAMES,
                   "noise_rad": "--noise-rad", "noise_tau_s": "--noise-tau-s"}
        raise option_error(exc, options, model_level="min_along_body_m") from exc  # the draw's own check
    try:
        load_checkpoint(args.checkpoint)  # refused before a data folder is made
        check_drivable(settings, [args.checkpoint])
    except (PolicyError, ValueError) as exc:
        raise CommandError(one_line(exc)) from exc
    torch.set_num_threads(1)
    library = open_library(args.data, "dagger", create=True)
    total = len(heights) * settings.rollouts_per_height
    progress = bar(total, desc="rollouts", json_output=args.json or args.progress_jsonl, unit="scene")
    lines = ProgressLines() if args.progress_jsonl else None
    done = [0]  # scenes recorded (a disabled bar counts nothing)

    def on_rollout(rollout) -> None:
        progress.update(1)
        done[0] += 1
        if lines is not None:
            lines.progress(done[0], total, force=done[0] == total, step=done[0], steps=total)

    try:
        rollouts = collect_rollouts(args.checkpoint, library, settings, on_rollout=on_rollout)
    except (PolicyError, RecordingError, EpisodeLibraryError) as exc:
        raise CommandError(one_line(exc)) from exc
    finally:
        progress.close()
        library.close()
    if lines is not None:
        lines.emit("result", **summarise(rollouts), scenes=[r.model_dump(mode="json") for r in rollouts])
        return 0
    if args.json:
        print(json.dumps({**summarise(rollouts), "scenes": [r.model_dump() for r in rollouts]}))
        return 0
    for r in rollouts:
        verdict = "reached and lifted" if r.rollout_lifting else "reached" if r.rollout_reaching else "failed"
        print(f"bed {r.bed_height_cm:g} cm  rollout {r.rollout_id} ({verdict})  relabelled by {r.demonstration_id}")
    counts = summarise(rollouts)
    noise = f", noise {settings.noise_rad:g} rad over {settings.noise_tau_s:g} s" if settings.noise_rad > 0 else ""
    print(f"{counts['rollouts']} rollouts (beta {settings.beta:g}{noise}): {counts['rollout_reaching']} reached, "
          f"{counts['rollout_lifting']} lifted; fine-tune with: studio train --init {args.checkpoint} "
          f"--data {args.data} --out RUN_DIR")
    return 0
