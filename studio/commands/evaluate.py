"""`studio eval`: the success table (paper Table I) over bed heights, trials in parallel."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from studio.core.progress import ProgressLines, bar


#: the most control steps a trial may run (60 s at 20 Hz; the task takes 13)
MAX_TRIAL_STEPS = 1200


def _heights(text: str) -> tuple[float, ...]:
    from studio.sim.exceptions import InvalidSetting
    from studio.sim.world import check_bed_height

    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"bed heights must be numbers in cm, e.g. 56,59,62 (got {text!r})") from exc
    if not values:
        raise argparse.ArgumentTypeError("give at least one bed height")
    if len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"each bed height once (got {text!r}): a height given twice is counted twice")
    for v in values:
        try:
            check_bed_height(v)
        except (ValueError, InvalidSetting) as exc:
            raise argparse.ArgumentTypeError(str(exc)) from exc
    return values


def register(parser: argparse.ArgumentParser) -> None:
    from studio.commands.options import add_drive_arguments, add_noise_arguments, add_scene_arguments, seed_number

    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--policy", choices=["scripted"], help="evaluate the scripted demonstrator")
    src.add_argument("--checkpoint", type=Path, help="evaluate a trained policy checkpoint (*.pt)")
    parser.add_argument("--ensemble", type=Path, nargs="+", default=[], metavar="CHECKPOINT",
                        help="more checkpoints (of the same kind) that drive with --checkpoint: each trial "
                             "commands the mean of their commands")
    add_drive_arguments(parser)
    add_scene_arguments(parser, "trials")
    add_noise_arguments(parser, "every trial", ": how well the source steers back")
    parser.add_argument("--trials", type=int, default=30, help="trials per bed height (default 30)")
    parser.add_argument("--bed-heights", type=_heights, default=(56.0, 59.0, 62.0, 65.0, 68.0, 71.0),
                        help="comma-separated cm (default 56,59,62,65,68,71; known: 59,65,71)")
    parser.add_argument("--seed", type=seed_number, default=0,
                        help="seeds mannequin placement, demonstrator variation and the --noise-rad push")
    parser.add_argument("--workers", type=int, default=None, help="parallel processes (default: CPU count)")
    parser.add_argument("--steps", type=int, default=260, help="control steps per trial (default 260 = 13 s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--progress-jsonl", action="store_true",
                        help="print one JSON object a line on stdout as trials end, for a job runner: "
                             '{"type": "progress", "step", "steps", "elapsed_s", "eta_s"}, {"type": "trial", '
                             '"bed_height_cm", "trial", "reaching_success", "lifting_success", "reasons"} and '
                             '{"type": "result", ...} (what --json prints) at the end')
    parser.add_argument("--trials-out", type=Path, default=None,
                        help="also write every trial (verdict, reasons, hand height, wrist torque, SKNet a / b) "
                             "as JSON lines")
    parser.add_argument("--plots", type=Path, default=None, metavar="DIR",
                        help="also write the plots of SPEC §10 into DIR (created): wrist_torque.png, "
                             "hand_height.png and sknet_ab.png (SKNet a / b; skipped for the scripted "
                             "demonstrator and a baseline model)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from policy.checkpoint import check_drivable
    from policy.exceptions import PolicyError
    from studio.commands.exceptions import CommandError, one_line, option_error
    from studio.commands.options import SCENE_OPTION_NAMES, drive_settings_from, scene_options
    from studio.evaluation.runner import PolicySpec, evaluate
    from studio.evaluation.scenes import SceneDraw
    from studio.teleop.perturbed import NoiseSettings

    if args.trials < 1:
        raise CommandError(f"--trials must be at least 1, got {args.trials}")
    if args.json and args.progress_jsonl:
        raise CommandError("give one of --json (one summary document) and --progress-jsonl (a line as it goes)")
    try:
        noise = NoiseSettings(noise_rad=args.noise_rad, noise_tau_s=args.noise_tau_s).model_dump()
    except ValidationError as exc:
        first = exc.errors()[0]
        option = "--" + str(first["loc"][0]).replace("_", "-")
        raise CommandError(f"{option}: {first['msg']} (got {first['input']})") from exc
    try:
        scenes = SceneDraw(seed=args.seed, **scene_options(args))
    except ValidationError as exc:
        raise option_error(exc, SCENE_OPTION_NAMES, model_level="min_along_body_m") from exc
    if args.plots is not None:
        _check_plots_dir(args.plots)
    if args.trials_out is not None:
        _check_trials_file(args.trials_out)
    if not 1 <= args.steps <= MAX_TRIAL_STEPS:
        raise CommandError(f"--steps must be 1-{MAX_TRIAL_STEPS} control steps, got {args.steps}")
    if args.workers is not None and args.workers < 1:
        raise CommandError(f"--workers must be at least 1, got {args.workers}")
    if args.ensemble and args.checkpoint is None:
        raise CommandError("--ensemble needs --checkpoint (the first policy of the ensemble)")
    if args.checkpoint is not None:
        paths = [args.checkpoint, *args.ensemble]
        for path in paths:
            if not path.is_file():
                raise CommandError(f"checkpoint not found: {path}")
        if args.ensemble:
            _check_ensemble(paths)
        try:
            drive = drive_settings_from(args, paths)  # an option not given: the checkpoint's own
            check_drivable(drive, paths)
        except (ValueError, PolicyError) as exc:
            raise CommandError(one_line(exc)) from exc
        spec = PolicySpec(kind="checkpoint", checkpoint=str(args.checkpoint.resolve()),
                          ensemble=tuple(str(p.resolve()) for p in args.ensemble), **drive.model_dump(), **noise)
    else:
        try:
            drive = drive_settings_from(args)
        except ValueError as exc:
            raise CommandError(str(exc)) from exc
        if drive.shaped:
            raise CommandError("--temporal-ensemble, --torque-feedforward and --no-feedforward need --checkpoint: "
                               "they shape a policy's predictions, the scripted demonstrator has none")
        spec = PolicySpec(kind="scripted", **noise)
    total = args.trials * len(args.bed_heights)
    progress = bar(total, desc="eval", json_output=args.json or args.progress_jsonl, unit="trial")
    lines = ProgressLines() if args.progress_jsonl else None
    failures: list[str] = []
    done = [0]  # trials ended (a disabled bar counts nothing)

    def on_trial(result) -> None:
        progress.update(1)
        done[0] += 1
        if lines is not None:
            verdict = result.verdict
            lines.emit("trial", bed_height_cm=result.bed_height_cm, trial=result.trial,
                       reaching_success=verdict.reaching_success, lifting_success=verdict.lifting_success,
                       reasons=verdict.reasons)
            lines.progress(done[0], total, force=done[0] == total, step=done[0], steps=total)
        if not (result.verdict.reaching_success and result.verdict.lifting_success):
            failures.append(f"{result.bed_height_cm:g} cm trial {result.trial}: " + "; ".join(result.verdict.reasons))

    report, trials = evaluate(spec, args.bed_heights, args.trials, seed=args.seed,
                              workers=args.workers or os.cpu_count(), steps=args.steps, on_trial=on_trial,
                              scenes=scenes)
    progress.close()
    if args.trials_out is not None:
        with open(args.trials_out, "w") as fh:
            for t in trials:
                fh.write(t.model_dump_json() + "\n")
    plots: list[Path] = []
    skipped: dict[str, str] = {}
    if args.plots is not None:
        from studio.evaluation.plots import SKNET_AB_PNG, SKNET_SKIPPED, has_sknet_weights, write_plots

        try:
            plots = write_plots(trials, args.plots)
        except OSError as exc:
            raise CommandError(f"--plots: cannot write into {args.plots}: {one_line(exc)}") from exc
        if not has_sknet_weights(trials):
            skipped[SKNET_AB_PNG] = SKNET_SKIPPED
    if args.json or lines is not None:
        out = report.model_dump(exclude_none=True)
        if report.drive is not None:  # in full, as a dagger scene reports it
            out["drive"] = report.drive.model_dump()
        if args.plots is not None:  # only then: the document is unchanged without --plots
            out["plots"] = [str(p) for p in plots]
            if skipped:
                out["plots_skipped"] = skipped
        if lines is not None:
            lines.emit("result", **out)
        else:
            print(json.dumps(out))
        return 0
    pushed = f" (pushed: {args.noise_rad:g} rad over {args.noise_tau_s:g} s)" if args.noise_rad > 0 else ""
    drive = ""
    if report.drive is not None:
        drive = (f" (driven: torque feed-forward {report.drive.torque_feedforward}, temporal ensemble "
                 f"{report.drive.temporal_ensemble}, velocity feed-forward {report.drive.velocity_feedforward})")
    scenes_note = ""
    if report.scenes is not None:
        s = report.scenes
        scenes_note = f" (scenes: placement ±{s.placement_xy_m * 100:g} cm"
        if s.restricted:
            scenes_note += f", ≥ {s.min_along_body_m * 100:g} cm along the body toward {s.along_side}"
        scenes_note += ")"
    print(f"policy: {report.policy}{pushed}{drive}{scenes_note}")
    print(f"{'bed cm':>7} {'known':>6} {'reaching':>9} {'lifting':>8}")
    for row in report.results:
        print(f"{row.bed_height_cm:7g} {'yes' if row.known else 'no':>6} "
              f"{row.reaching_success:>4}/{row.trials:<4} {row.lifting_success:>3}/{row.trials:<4}")
    for group, known in (("known", True), ("unknown", False)):
        rows = [r for r in report.results if r.known == known]
        if rows:
            n = sum(r.trials for r in rows)
            print(f"{group:>8}: reaching {sum(r.reaching_success for r in rows)}/{n}, "
                  f"lifting {sum(r.lifting_success for r in rows)}/{n}")
    for line in failures[:20]:
        print("  failed:", line)
    for path in plots:
        print("plot:", path)
    for note in skipped.values():
        print("plot:", note)
    return 0


def _check_plots_dir(path: Path) -> None:
    """Refuse, before any trial, a --plots folder that cannot be made or written into."""
    from studio.commands.exceptions import CommandError

    if path.exists() and not path.is_dir():
        raise CommandError(f"--plots: {path} exists and is not a folder")
    parent = path
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise CommandError(f"--plots: cannot write into {parent}")


def _check_trials_file(path: Path) -> None:
    """Refuse, before any trial, a --trials-out file that cannot be written (not after the trials)."""
    from studio.commands.exceptions import CommandError

    if path.is_dir():
        raise CommandError(f"--trials-out: {path} is a folder; give a file (e.g. {path / 'trials.jsonl'})")
    if not path.parent.is_dir() or not os.access(path.parent, os.W_OK | os.X_OK):
        raise CommandError(f"--trials-out: cannot write into {path.parent} (it must be an existing, writable folder)")


def _check_ensemble(paths) -> None:
    """Refuse, before any trial, an ensemble whose checkpoints cannot drive one world together."""
    from policy.checkpoint import load_checkpoint
    from policy.exceptions import PolicyError
    from studio.commands.exceptions import CommandError, one_line

    seen = []
    for path in paths:
        try:
            model = load_checkpoint(path).metadata.model
        except PolicyError as exc:
            raise CommandError(one_line(exc)) from exc
        seen.append((path, model.kind, model.image_size_px))
    first = seen[0]
    for path, kind, size in seen[1:]:
        if (kind, size) != first[1:]:
            raise CommandError(f"--ensemble: {path} is a {kind} policy on {size} px images, {first[0]} a "
                               f"{first[1]} policy on {first[2]} px; an ensemble's policies must match")
