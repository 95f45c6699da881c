"""A policy checkpoint with a wider LSTM state or a point skip that behaves exactly as the original.

    python -m research.widen_lstm CHECKPOINT OUT.pt [--hidden 128] [--point-skip] [--seed 0]

The new units get freshly initialised weights into their gates and zero weights out of them
(into the old units' gates and into the joint and point heads); the point skip
(``ModelConfig.point_skip``: the attention points straight into the joint head) starts at
zero. So until training moves those the policy's every output is the original's. Fine-tune
it with `studio train --init OUT.pt ...`, which takes the architecture from the checkpoint. The
optimiser state is not carried over (it does not fit the new shapes). The metadata keeps the
source's training record (epoch, losses, data, bounds: it computes the same function) with the
new architecture and a new creation time.
"""
from __future__ import annotations

import argparse
import sys

import torch
from pydantic import ValidationError

from policy.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from policy.config import utc_now
from policy.model.sarnn import SARNN

GATES = 4  # torch's LSTM stacks the input, forget, cell and output gates' rows
HEADS_READING_THE_STATE = ("joint_head.weight", "point_head.weight")


def widen(checkpoint: str, out: str, hidden: int | None = None, seed: int = 0,
          point_skip: bool = False) -> tuple[int, bool]:
    """Write the widened checkpoint (``hidden`` None: the state as it is) to ``out``, with a
    point skip if asked (a source's own skip is kept); its parameter count and whether it has
    a point skip."""
    source = load_checkpoint(checkpoint)
    old_hidden = source.metadata.model.hidden_size
    if point_skip and source.metadata.model.point_skip:
        raise ValueError(f"{checkpoint} has a point skip already: drop --point-skip")
    if hidden is None and not point_skip:
        raise ValueError("nothing to change: give a wider state (--hidden), a point skip (--point-skip) or both")
    hidden = old_hidden if hidden is None else hidden
    if hidden < old_hidden or (hidden == old_hidden and not point_skip):
        raise ValueError(f"--hidden {hidden} does not widen the state ({old_hidden} already)")
    model_config = type(source.metadata.model).model_validate({**source.metadata.model.model_dump(),
                                                               "hidden_size": hidden,
                                                               "point_skip": point_skip or source.metadata.model.point_skip})
    train_config = source.metadata.train_config.model_copy(update={"model": model_config})
    metadata = source.metadata.model_copy(update={"model": model_config, "train_config": train_config,
                                                  "created": utc_now()})
    torch.manual_seed(seed)
    model = SARNN(model_config)  # its fresh weights are the new units' (a new point skip's are zero)
    weights = model.state_dict()
    for name, old in source.state_dict.items():
        new = weights[name].clone()
        if name.startswith("lstm."):
            for g in range(GATES):
                rows_new, rows_old = slice(g * hidden, g * hidden + old_hidden), slice(g * old_hidden, (g + 1) * old_hidden)
                if name.startswith("lstm.weight_hh"):
                    new[rows_new, :old_hidden] = old[rows_old]
                    new[rows_new, old_hidden:] = 0.0  # the new units do not drive the old ones
                else:
                    new[rows_new] = old[rows_old]
        elif name in HEADS_READING_THE_STATE:
            new.zero_()  # nor the heads
            new[:, :old_hidden] = old
        elif new.shape == old.shape:
            new = old.clone()
        else:
            raise CheckpointError(f"{checkpoint}: {name} depends on the state size in a way this script does not know")
        weights[name] = new
    model.load_state_dict(weights)
    save_checkpoint(out, model, metadata)
    return sum(p.numel() for p in model.parameters()), model_config.point_skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("out")
    ap.add_argument("--hidden", type=int, default=None, help="the new LSTM state size (default: as it is)")
    ap.add_argument("--point-skip", action="store_true",
                    help="add the attention points' straight path into the joint head (starts at zero)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the new units' initial weights")
    args = ap.parse_args(argv)
    if args.hidden is None and not args.point_skip:
        ap.error("give --hidden, --point-skip or both")
    try:
        params, has_skip = widen(args.checkpoint, args.out, args.hidden, args.seed, args.point_skip)
    except ValidationError as exc:
        print(f"error: --hidden {args.hidden}: {exc.errors()[0]['msg']}", file=sys.stderr)
        return 2
    except (CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    skip = ", point skip" if has_skip else ""
    print(f"{args.out}: LSTM state {args.hidden or 'as before'}{skip}, {params} parameters")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
