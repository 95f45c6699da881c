"""`studio demo --episodes N [--bed-heights 59,65,71] [--data DIR] [--seed S]`."""

from __future__ import annotations

import argparse
import json

from studio.commands.exceptions import CommandError, one_line
from studio.commands.options import open_library, parse_bed_heights, seed_number
from studio.episodes.library import DEFAULT_DATA_DIR
from studio.core.progress import bar
from studio.workflows.demo import TRAINING_BED_HEIGHTS_CM, record_scripted_episodes
from studio.recording.exceptions import RecordingError
from studio.teleop.scripted import EPISODE_STEPS


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, required=True, metavar="N", help="how many episodes to record")
    parser.add_argument("--bed-heights", default=",".join(f"{h:g}" for h in TRAINING_BED_HEIGHTS_CM),
                        metavar="CM,CM,..", help="bed heights to cycle through (default: 59,65,71)")
    parser.add_argument("--data", default=DEFAULT_DATA_DIR, metavar="DIR",
                        help=f"data folder (default: {DEFAULT_DATA_DIR}/)")
    parser.add_argument("--seed", type=seed_number, default=0, help="seed of the first episode (episode i uses seed+i)")
    parser.add_argument("--steps", type=int, default=EPISODE_STEPS, help=f"at most this many steps per episode (default {EPISODE_STEPS}); a demonstration "
                             "ends earlier when the demonstrator has finished the task")
    parser.add_argument("--operator", default="", help="name written into the episodes' metadata")
    parser.add_argument("--json", action="store_true", help='print {"episodes": [...]} when done')
    parser.set_defaults(func=_demo)


def _demo(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise CommandError(f"--episodes must be at least 1, got {args.episodes}")
    if args.steps < 1:
        raise CommandError(f"--steps must be at least 1, got {args.steps}")
    heights = parse_bed_heights(args.bed_heights)
    library = open_library(args.data, "demo", create=True)
    progress = bar(args.episodes * args.steps, desc="recording", json_output=args.json, unit="step")

    def on_step(episode: int, step: int) -> None:
        progress.update(1)
        if step == 1:
            progress.set_postfix_str(f"episode {episode + 1}/{args.episodes}, bed {heights[episode % len(heights)]:g} cm")

    try:
        episodes = record_scripted_episodes(library, args.episodes, heights, seed=args.seed, steps=args.steps,
                                            operator=args.operator, on_step=on_step)
    except RecordingError as exc:
        raise CommandError(one_line(exc)) from exc
    finally:
        progress.close()
        library.close()
    if args.json:
        print(json.dumps({"episodes": [{"id": e.id, "file": str(e.path.resolve()), "steps": e.steps,
                                         "bed_height_cm": e.bed_height_cm, "seed": e.seed} for e in episodes]}))
    else:
        for e in episodes:
            print(f"recorded {e.id}  bed {e.bed_height_cm:g} cm  seed {e.seed}  {e.steps} steps  {e.path}")
    return 0
