"""``studio headline --out DIR [--model sknet|baseline] [--threads N] [--json]``: the shipped policy's whole chain, from
nine scripted demonstrations through the DAgger iterations to 13xs, then the two
``studio improve`` rounds (see :mod:`studio.workflows.headline`); about 4 hours on 2 cores.

Resumable: run the same command again after an interruption and it goes on after the last
finished step (a training cut off goes on from its last epoch).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from studio.commands.improve import add_recipe_arguments, checked_threads, run_recipe_command
from studio.workflows.headline import DEFAULT_MODEL, MODELS, headline_recipe


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="the run folder: data, trainings, step markers and logs "
                             "(OUT/it13xs: the chain's policy; OUT/ft2/last.pt: the result)")
    parser.add_argument("--model", choices=MODELS, default=DEFAULT_MODEL,
                        help="the start policy's proprioceptive encoder (default sknet, the shipped "
                             "policy's; baseline: the paper's ablation through the same recipe)")
    add_recipe_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return run_recipe_command(headline_recipe(args.out, checked_threads(args), model=args.model), args.json)
