"""How low each policy's left palm comes in the reach, per bed height, against a reference on the same scenes.

    python -m research.slide_height REF=TRIALS.jsonl[,..] NAME=TRIALS.jsonl[,..] [NAME=..] [--json]

The files are `studio eval --trials-out` JSON lines; the first NAME is the reference (the scripted
demonstrator, `studio eval --policy scripted --seed S --trials-out ..`, at the eval seeds the
policies were evaluated at). The reach comes down beside the neck and slides along the mattress
into the gap under it, whose floor is the mattress: the demonstrator's palm (its position as
recorded, `left_hand_height_m`) slides ~3.5 cm over the mattress, and at ~2.3 the hand presses
it, the wrist torque rises over 1 N·m and the checker reads a lift onset or a pressed reach. So
for each trial this takes the lowest the palm comes over the mattress before the reach ends (the
checker's own end, `reach_end_step`: the lift onset; without one, the step after the insertion) — where the reach starts high, that
is the slide's low point. Per bed height it reports each policy's median and lowest, the median of
its difference from the reference scene by scene (negative: lower), and where a policy failed,
those trials' lows.
A policy whose palm slides a centimetre under the demonstrator's has used up the gap's margin.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from studio.evaluation.runner import TrialResult
from studio.evaluation.success import reach_end_step
from studio.commands.options import named_trial_files
from studio.evaluation.exceptions import TrialsFileError
from studio.evaluation.trials import Scene, read_trials


def reach_low_cm(trial: TrialResult) -> float | None:
    """The lowest the left palm comes over the mattress (cm) before the reach ends; None without readings."""
    v = trial.verdict
    heights = np.asarray(trial.left_hand_height_m, dtype=float)
    end = min(reach_end_step(v.insertion_step, v.lift_onset_step, len(heights)), len(heights))
    if end <= 0:
        return None
    return float(100 * heights[:end].min() - trial.bed_height_cm)


def _failed(trial: TrialResult) -> bool:
    return not (trial.verdict.reaching_success and trial.verdict.lifting_success)


def compare(reference: dict[Scene, TrialResult], policies: dict[str, dict[Scene, TrialResult]]) -> dict:
    """The report as a dict: per policy, per bed height (see the module docstring)."""
    report: dict = {"reference": {}, "policies": {}}
    ref_low = {s: reach_low_cm(t) for s, t in reference.items()}
    heights = sorted({s[0] for s in reference})
    for h in heights:
        lows = [x for s, x in ref_low.items() if s[0] == h and x is not None]
        if lows:
            report["reference"][f"{h:g}"] = {"trials": len(lows), "median_cm": round(float(np.median(lows)), 2),
                                            "lowest_cm": round(float(np.min(lows)), 2)}
    for name, trials in policies.items():
        shared = [s for s in trials if s in reference]
        if not shared:
            raise SystemExit(f"{name} shares no scene with the reference: evaluate both at the same eval seeds")
        own_low = {s: reach_low_cm(trials[s]) for s in shared}
        rows = {}
        for h in sorted({s[0] for s in shared}):
            scenes = [s for s in shared if s[0] == h and own_low[s] is not None and ref_low[s] is not None]
            if not scenes:
                continue
            low = np.array([own_low[s] for s in scenes])
            diff = low - np.array([ref_low[s] for s in scenes])
            rows[f"{h:g}"] = {"trials": len(scenes), "median_cm": round(float(np.median(low)), 2),
                              "lowest_cm": round(float(low.min()), 2),
                              "median_vs_reference_cm": round(float(np.median(diff)), 2),
                              "failed_lows_cm": sorted(round(float(x), 2) for s, x in zip(scenes, low)
                                                       if _failed(trials[s]))}
        report["policies"][name] = rows
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("reference", type=named_trial_files, metavar="REF=TRIALS.jsonl[,..]")
    parser.add_argument("policies", nargs="+", type=named_trial_files, metavar="NAME=TRIALS.jsonl[,..]")
    parser.add_argument("--json", action="store_true", help="print the report as one JSON object")
    args = parser.parse_args(argv)
    names = [args.reference[0]] + [name for name, _ in args.policies]
    if len(set(names)) != len(names):
        parser.error("each NAME once")
    try:
        reference = read_trials(args.reference[1])
        policies = {name: read_trials(paths) for name, paths in args.policies}
    except TrialsFileError as exc:
        raise SystemExit(str(exc)) from exc
    report = compare(reference, policies)
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"lowest palm over the mattress in the reach, cm (median / lowest); reference {names[0]}:")
    for h, r in report["reference"].items():
        print(f"  {h} cm: {r['median_cm']:.2f} / {r['lowest_cm']:.2f} ({r['trials']} trials)")
    for name, rows in report["policies"].items():
        print(f"{name}:")
        for h, r in rows.items():
            failed = f"; failed at {', '.join(f'{x:.2f}' for x in r['failed_lows_cm'])}" if r["failed_lows_cm"] else ""
            print(f"  {h} cm: {r['median_cm']:.2f} / {r['lowest_cm']:.2f}, {r['median_vs_reference_cm']:+.2f} "
                  f"against the reference ({r['trials']} trials){failed}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
