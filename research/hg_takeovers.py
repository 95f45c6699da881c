"""Policy rollouts with takeovers by the scripted demonstrator standing in for the operator (HG-DAgger's data).

    python -m research.hg_takeovers --checkpoint CKPT --data DIR [--bed-heights 59,65,71] [--rollouts N]
        [--seed S] [--corridor-cm 3] [--back-within-cm 1.5] [--back-after-steps 5] [--steps 260] [--json]

Per scene (the scenes `studio dagger --seed S --rollouts N` draws): the demonstrator's run (kept,
tagged relabel-only: the reference), then the policy's run (an AutonomousRun, hard mode, recorded
with each step's driver) in which the demonstrator takes over when the left palm leaves the
reference path by more than the corridor, and hands back once it has been back within
--back-within-cm for --back-after-steps steps (see `studio.workflows.takeover`). Then fine-tune
on the operator's steps: `studio train --init CKPT --imitate operator ...` (docs/research/hg-dagger.md).
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import torch


def main(argv: list[str] | None = None) -> int:
    from policy.checkpoint import checkpoint_drive
    from studio.commands.options import open_library, parse_bed_heights
    from studio.evaluation.runner import KNOWN_BED_HEIGHTS_CM
    from studio.teleop.scripted import EPISODE_STEPS
    from studio.workflows.takeover import (
        BACK_AFTER_STEPS,
        BACK_WITHIN_M,
        CORRIDOR_M,
        TakeoverSettings,
        collect_takeover_rollouts,
    )

    parser = argparse.ArgumentParser(prog="python -m research.hg_takeovers", description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", required=True, help="the policy that drives (*.pt)")
    parser.add_argument("--data", required=True, metavar="DIR", help="episode data folder the episodes go into")
    parser.add_argument("--bed-heights", default=",".join(f"{h:g}" for h in KNOWN_BED_HEIGHTS_CM), metavar="CM,CM,..")
    parser.add_argument("--rollouts", type=int, default=10, metavar="N", help="scenes per bed height (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="seeds the scenes (as studio dagger --seed)")
    parser.add_argument("--corridor-cm", type=float, default=CORRIDOR_M * 100)
    parser.add_argument("--back-within-cm", type=float, default=BACK_WITHIN_M * 100)
    parser.add_argument("--back-after-steps", type=int, default=BACK_AFTER_STEPS)
    parser.add_argument("--steps", type=int, default=EPISODE_STEPS, help=f"steps per episode (default {EPISODE_STEPS})")
    parser.add_argument("--json", action="store_true", help="print one JSON object when done")
    args = parser.parse_args(argv)

    torch.set_num_threads(1)
    settings = TakeoverSettings(bed_heights_cm=tuple(parse_bed_heights(args.bed_heights)),
                                rollouts_per_height=args.rollouts, seed=args.seed,
                                corridor_m=args.corridor_cm / 100, back_within_m=args.back_within_cm / 100,
                                back_after_steps=args.back_after_steps,
                                **checkpoint_drive([args.checkpoint]).model_dump())
    library = open_library(args.data, "research.hg_takeovers", create=True)
    started = time.perf_counter()

    def on_rollout(r) -> None:
        verdict = "reached and lifted" if r.rollout_lifting else "reached" if r.rollout_reaching else "failed"
        print(f"bed {r.bed_height_cm:g} cm seed {r.seed}: {r.rollout_id} ({verdict}), operator drove "
              f"{r.operator_steps}/{r.steps} steps in {len(r.takeovers)} takeover(s), farthest "
              f"{r.max_distance_m * 100:.1f} cm off  [{time.perf_counter() - started:.0f} s]",
              file=sys.stderr, flush=True)

    try:
        rollouts = collect_takeover_rollouts(args.checkpoint, library, settings, steps=args.steps,
                                             on_rollout=on_rollout)
    finally:
        library.close()
    summary = {"rollouts": len(rollouts), "with_takeover": sum(bool(r.takeovers) for r in rollouts),
               "operator_steps": sum(r.operator_steps for r in rollouts), "steps": sum(r.steps for r in rollouts),
               "rollout_reaching": sum(r.rollout_reaching for r in rollouts),
               "rollout_lifting": sum(r.rollout_lifting for r in rollouts),
               "elapsed_s": round(time.perf_counter() - started, 1)}
    if args.json:
        print(json.dumps({**summary, "scenes": [r.model_dump() for r in rollouts]}))
    else:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
