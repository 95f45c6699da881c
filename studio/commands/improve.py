"""``studio improve --start CHECKPOINT [--rounds N] --out DIR [--threads N] [--json]``: rounds of
demonstrator-relabelled rollouts and an anchored fine-tune (see :mod:`studio.workflows.headline`).

From ``policy/pretrained/sknet_13xs.pt`` its two rounds made the shipped policy. Resumable: run
the same command again after an interruption and it goes on after the last finished step.
"""

from __future__ import annotations

import argparse
import sys
from datetime import datetime
from pathlib import Path

from studio.commands.exceptions import CommandError


def register(parser: argparse.ArgumentParser) -> None:
    from studio.workflows.headline import DEFAULT_ROUNDS

    parser.add_argument("--start", type=Path, required=True, metavar="CHECKPOINT",
                        help="the policy round 1 drives and fine-tunes (*.pt); "
                             "policy/pretrained/sknet_13xs.pt gives the shipped policy")
    parser.add_argument("--rounds", type=int, default=DEFAULT_ROUNDS, metavar="N",
                        help=f"rounds, each from the one before (default {DEFAULT_ROUNDS})")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="the run folder: data, trainings, step markers and logs (OUT/ftN/last.pt is round N)")
    add_recipe_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from studio.workflows.headline import improve_recipe

    if args.rounds < 1:
        raise CommandError(f"--rounds must be at least 1, got {args.rounds}")
    if not args.start.is_file():
        raise CommandError(f"--start {args.start}: no such checkpoint")
    from policy.checkpoint import load_checkpoint
    from policy.exceptions import PolicyError
    from studio.commands.exceptions import one_line

    try:
        load_checkpoint(args.start)  # refused before anything is recorded or the folder is claimed
    except PolicyError as exc:
        raise CommandError(f"--start: {one_line(exc)}") from exc
    return run_recipe_command(improve_recipe(args.out, args.start, args.rounds, checked_threads(args)), args.json)


def add_recipe_arguments(parser: argparse.ArgumentParser) -> None:
    """``--threads`` and ``--json``, shared by the recipe commands."""
    from studio.workflows.headline import DEFAULT_THREADS

    parser.add_argument("--threads", type=int, default=DEFAULT_THREADS, metavar="N",
                        help=f"torch threads of each training (default {DEFAULT_THREADS})")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON line per finished step and a summary object last")


def run_recipe_command(recipe, json_output: bool) -> int:
    """Run ``recipe`` with a bar over its steps on a terminal, step lines on stderr, and the
    result (or, with ``json_output``, one JSON line per step and the summary) on stdout."""
    from studio.core.progress import bar
    from studio.workflows.exceptions import RecipeError
    from studio.workflows.recipe import run_recipe

    progress = bar(len(recipe.steps), desc=recipe.name, json_output=json_output, unit="step")

    def log(message: str) -> None:
        progress.write(f"[{recipe.name} {datetime.now():%H:%M:%S}] {message}", file=sys.stderr)

    def on_step(record) -> None:
        progress.update(1)
        if json_output:
            print(record.model_dump_json(), flush=True)

    try:
        summary = run_recipe(recipe, log=log, on_start=lambda step, _: progress.set_postfix_str(step.name),
                             on_step=on_step)
    except RecipeError as exc:
        raise CommandError(str(exc)) from exc
    finally:
        progress.close()
    if json_output:
        print(summary.model_dump_json())
    else:
        print(f"{summary.recipe}: {summary.ran} steps ran, {summary.skipped} finished before; the policy is "
              f"{summary.checkpoint}; evaluate it with: {summary.evaluate}")
    return 0


def checked_threads(args: argparse.Namespace) -> int:
    """``--threads``, at least 1."""
    if args.threads < 1:
        raise CommandError(f"--threads must be at least 1, got {args.threads}")
    return args.threads
