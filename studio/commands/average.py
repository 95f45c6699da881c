"""``studio average CKPT CKPT [...] --out PATH [--weights W,W,..] [--json]``: a weight average
of policies fine-tuned from one start (see :mod:`policy.average`), evaluated like any other
checkpoint with ``studio eval --checkpoint PATH``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from studio.commands.exceptions import CommandError
from studio.commands.options import comma_separated


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoints", nargs="+", type=Path, metavar="CHECKPOINT",
                        help="two or more checkpoints (*.pt) with the same architecture and normalisation bounds, "
                             "e.g. DAgger iterations fine-tuned from one start")
    parser.add_argument("--out", type=Path, required=True, help="where to write the average (must not exist)")
    parser.add_argument("--weights", type=comma_separated(float, "numbers"), default=None, metavar="W,W,..",
                        help="one positive weight per checkpoint, normalised to sum 1 (default: equal)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from policy.average import save_average
    from policy.exceptions import PolicyError

    torch.set_num_threads(1)
    try:
        averaged = save_average(args.out, args.checkpoints, args.weights)
    except PolicyError as exc:
        raise CommandError(str(exc)) from exc
    sources = [s.model_dump() for s in averaged.metadata.averaged_from]
    if args.json:
        print(json.dumps({"out": str(args.out), "model": averaged.metadata.model.kind, "averaged_from": sources}))
        return 0
    parts = ", ".join(f"{s['path']} × {s['weight']:.3g}" for s in sources)
    print(f"wrote {args.out}: the {averaged.metadata.model.kind} weights of {parts}; "
          f"evaluate it with: studio eval --checkpoint {args.out}")
    return 0
