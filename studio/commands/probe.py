"""``studio probe --checkpoint PATH [--data DIR] [--json]``: which inputs a policy's step follows.

Runs :func:`policy.probe.input_reliance` on the checkpoint's own training demonstrations and
prints, per window of steps, the share of the between-bed difference in the demonstrated
step that the images alone, the joints alone, and both together reproduce.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from studio.commands.exceptions import CommandError
from studio.commands.options import comma_separated


def register(parser: argparse.ArgumentParser) -> None:
    from policy.probe import DEFAULT_WINDOW_EDGES

    parser.add_argument("--checkpoint", type=Path, required=True, help="a policy checkpoint (*.pt)")
    parser.add_argument("--data", default=None, metavar="DIR",
                        help="the episode data folder it was trained from (default: the one its run used)")
    parser.add_argument("--windows", type=comma_separated(int, "step numbers"), default=DEFAULT_WINDOW_EDGES, metavar="E0,E1,...",
                        help="window edges in steps (default " + ",".join(map(str, DEFAULT_WINDOW_EDGES)) + ")")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from policy.checkpoint import load_checkpoint
    from policy.data import load_dataset
    from policy.exceptions import PolicyError
    from policy.exceptions import ProbeError
    from policy.probe import input_reliance
    from studio.episodes import EpisodeLibrary, EpisodeLibraryError
    from studio.recording import RecordingError

    torch.set_num_threads(1)
    try:
        checkpoint = load_checkpoint(args.checkpoint)
        meta = checkpoint.metadata
        if meta.averaged_from:
            raise CommandError(f"{args.checkpoint} is a weight average (studio average) with no one training set to "
                               f"probe on; probe one of its sources: "
                               + ", ".join(s.path for s in meta.averaged_from))
        data_dir = Path(args.data or meta.train_config.data_dir)
        if not data_dir.is_dir():
            given = "" if args.data else " (the run's --data, relative to where it was trained; pass --data DIR)"
            raise CommandError(f"no episode data folder at {data_dir}{given}")
        with EpisodeLibrary(data_dir) as library:
            summaries = [library.get(i) for i in meta.train_episode_ids]
            dataset = load_dataset(library, summaries, bounds=meta.bounds, sequence_steps=meta.sequence_steps,
                                   compensation=meta.train_config.compensation)
        if dataset.data_hash != meta.data_hash:
            raise CommandError(f"the episodes in {data_dir} are not the ones {args.checkpoint} was trained on "
                               f"(data hash {meta.data_hash[:12]} then, {dataset.data_hash[:12]} now)")
        report = input_reliance(checkpoint.build_model(), dataset, [s.bed_height_cm for s in summaries],
                                args.windows)
    except (PolicyError, ProbeError, EpisodeLibraryError, RecordingError) as exc:
        raise CommandError(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from exc
    if args.json:
        print(json.dumps({"checkpoint": str(args.checkpoint), **report.model_dump()}))
        return 0

    def cell(x: float | None) -> str:
        return "     -" if x is None else f"{x:+6.2f}"

    print(f"{args.checkpoint}: {report.pairs} ordered pairs of its demonstrations at different bed heights")
    print("share of the demonstrated step difference the prediction follows")
    print("(joints if ignored: the joints' share of a model that ignores them; the step is measured from J)")
    print(f"{'steps':>9}  images  joints  (if ignored)    both  demonstrated difference (RMS)")
    for w in report.windows:
        print(f"{w.start_step:>4}-{w.stop_step:<4}  {cell(w.images)}  {cell(w.joints)}  ({cell(w.joints_if_ignored)})"
              f"      {cell(w.both)}  {w.demonstrated_rms:.5f}")
    return 0
