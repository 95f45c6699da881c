"""Which evaluation scenes several policies fail, and where along the body the mannequin lay in them.

    python -m research.shared_failures NAME=TRIALS.jsonl[,TRIALS.jsonl..] NAME=.. [--min-policies K]
        [--far-cm 2] [--json]

Each NAME is one policy; its files are `studio eval --trials-out` JSON lines (one file per eval
seed, say). A scene is a trial's bed height and seed, so the same eval seed gives every policy
the same scenes; only the scenes every policy was evaluated on are compared. A failure is a
trial that did not both reach and lift. The report says how many scenes fail for 1, 2, ..
policies, lists those failed by at least --min-policies (default: all but one) with the
mannequin's placement and each failing policy's first reason, and splits each policy's failure
rate by where the mannequin lay along the body: at least --far-cm toward the bed's head end
(dx ≤ −far), as far toward its foot end, or between. A failure whose reach pressed (the left
wrist at or over 1 N·m) also says where: the first step over the limit and the left palm's height
over the mattress then — on the way down (the palm ≥ 8 cm up) or low (in the slide under the
neck the demonstrator's palm reads ~3.5 cm up, and one that presses the mattress ~2.3) — and each
policy's pressed reaches are counted both ways (`research.slide_height` says how low each policy's
palm slides).
Failures that gather on the same scenes across training seeds are the recipe's, not the draw's.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter

import numpy as np

from studio.evaluation.runner import TrialResult
from studio.evaluation.scenes import along_body_m
from studio.evaluation.success import WRIST_TORQUE_THRESHOLD_NM, reach_end_step
from studio.commands.options import named_trial_files
from studio.evaluation.exceptions import TrialsFileError
from studio.evaluation.trials import Scene, read_trials
from studio.sim.world import MannequinPlacement

# a reach pressed "on the way down" where the palm was at least this high over the mattress when
# the wrist first reached the limit: the demonstrator's descent rounds its corner 4.5 cm over its
# slide height (3.75 cm, the palm's upper surface), and in the slide the palm's position as
# recorded (`left_hand_height_m`) reads ~3.5 cm over the mattress (~2.3 where it presses it)
DOWN_FROM_CM = 8.0


def failed(trial: TrialResult) -> bool:
    return not (trial.verdict.reaching_success and trial.verdict.lifting_success)


def first_press(trial: TrialResult) -> dict | None:
    """Where the reach first pressed: the first reaching step with the left wrist torque at or
    over the limit and the left palm's height over the mattress then (cm); None where it never did
    (or the file has no per-step readings)."""
    tau = np.abs(np.asarray(trial.wrist_torque_nm, dtype=float))
    v = trial.verdict
    end = min(reach_end_step(v.insertion_step, v.lift_onset_step, len(tau)), len(tau), len(trial.left_hand_height_m))
    over = np.flatnonzero(tau[:end] >= WRIST_TORQUE_THRESHOLD_NM)
    if over.size == 0:
        return None
    step = int(over[0])
    palm_cm = 100 * trial.left_hand_height_m[step] - trial.bed_height_cm
    return {"step": step, "palm_over_mattress_cm": round(palm_cm, 1),
            "where": "down" if palm_cm >= DOWN_FROM_CM else "low"}


def side(placement: MannequinPlacement, far_m: float) -> str:
    for toward in ("head", "feet"):
        if along_body_m(placement, toward) >= far_m:
            return toward
    return "between"


def compare(policies: dict[str, dict[Scene, TrialResult]], min_policies: int, far_m: float) -> dict:
    """The report as a dict (see the module docstring)."""
    scenes = sorted(set.intersection(*(set(t) for t in policies.values())))
    if not scenes:
        raise SystemExit("the policies share no scene: evaluate them at the same eval seeds and heights")
    failures = {name: {s for s in scenes if failed(trials[s])} for name, trials in policies.items()}
    times_failed = Counter(s for fails in failures.values() for s in fails)
    shared = [s for s in scenes if times_failed[s] >= min_policies]
    shared_set = set(shared)
    first = next(iter(policies.values()))
    # where studio eval laid the mannequin: its trial's seed, drawn in the trial's range (±3 cm unless --placement-cm)
    placement = {s: MannequinPlacement.sample(s[1], xy_m=first[s].placement_xy_m) for s in scenes}
    where = {s: side(placement[s], far_m) for s in scenes}
    press = {name: {s: first_press(policies[name][s]) for s in fails} for name, fails in failures.items()}
    scenes_on = Counter(where.values())
    return {
        "scenes": len(scenes),
        "failed_by_n_policies": {str(n): k for n, k in sorted(Counter(times_failed.values()).items())},
        "shared": [{"bed_height_cm": s[0], "trial": first[s].trial, "seed": s[1], "policies_failed": times_failed[s],
                    "dx_cm": round(100 * placement[s].dx_m, 2), "dy_cm": round(100 * placement[s].dy_m, 2),
                    "reasons": {n: (policies[n][s].verdict.reasons or ["-"])[0] for n in policies if s in failures[n]},
                    "pressed": {n: press[n][s] for n in policies if s in failures[n] and press[n][s] is not None}}
                   for s in shared],
        "policies": {name: {"scenes_read": len(policies[name]), "failures": len(fails),
                            "on_shared_scenes": len(fails & shared_set),
                            "pressed": {k: sum(p is not None and p["where"] == k for p in press[name].values())
                                        for k in ("down", "low")},
                            "failure_rate_by_side": {k: round(sum(where[s] == k for s in fails) / scenes_on[k], 4)
                                                     for k in ("head", "between", "feet") if scenes_on[k]}}
                     for name, fails in failures.items()},
        "scenes_by_side": dict(scenes_on),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("policies", nargs="+", type=named_trial_files, metavar="NAME=TRIALS.jsonl[,..]")
    parser.add_argument("--min-policies", type=int, default=None,
                        help="list the scenes failed by at least this many policies (default: all but one, at least 1)")
    parser.add_argument("--far-cm", type=float, default=2.0, help="far along the body from this (default 2 cm)")
    parser.add_argument("--json", action="store_true", help="print the report as one JSON object")
    args = parser.parse_args(argv)
    names = [name for name, _ in args.policies]
    if len(set(names)) != len(names):
        parser.error("each NAME once")
    min_policies = args.min_policies if args.min_policies is not None else max(1, len(names) - 1)
    if not 1 <= min_policies <= len(names):
        parser.error(f"--min-policies must be 1..{len(names)}")
    if not (math.isfinite(args.far_cm) and args.far_cm > 0):
        parser.error(f"--far-cm must be a positive number of cm, got {args.far_cm:g}")
    try:
        policies = {name: read_trials(paths) for name, paths in args.policies}
    except TrialsFileError as exc:
        raise SystemExit(str(exc)) from exc
    report = compare(policies, min_policies, args.far_cm / 100)
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{report['scenes']} scenes; failed by n policies: {report['failed_by_n_policies']}")
    print(f"scenes failed by at least {min_policies}:")
    for s in report["shared"]:
        print(f"  {s['bed_height_cm']:g} cm trial {s['trial']} (seed {s['seed']}): dx {s['dx_cm']:+.1f} cm, "
              f"dy {s['dy_cm']:+.1f} cm, failed by {s['policies_failed']}")
        for reason, who in _grouped(s["reasons"]).items():
            print(f"      {', '.join(who)}: {reason}")
        for name, p in s["pressed"].items():
            print(f"      {name} first over {WRIST_TORQUE_THRESHOLD_NM:g} N·m at step {p['step']}, "
                  f"palm {p['palm_over_mattress_cm']:.1f} cm over the mattress ({_WHERE[p['where']]})")
    print(f"scenes by side (far = {args.far_cm:g} cm): {report['scenes_by_side']}")
    for name, p in report["policies"].items():
        rates = ", ".join(f"{k} {100 * v:.1f} %" for k, v in p["failure_rate_by_side"].items())
        print(f"{name}: {p['failures']} failures in {report['scenes']} scenes compared (of {p['scenes_read']} read), "
              f"{p['on_shared_scenes']} on those listed; failure rate {rates}; pressed in the reach "
              f"{p['pressed']['down']} on the way down, {p['pressed']['low']} low")
    return 0


_WHERE = {"down": "on the way down", "low": "low, below the descent's corner"}


def _grouped(reasons: dict[str, str]) -> dict[str, list[str]]:
    grouped: dict[str, list[str]] = {}
    for name, reason in reasons.items():
        grouped.setdefault(reason, []).append(name)
    return grouped


if __name__ == "__main__":
    sys.exit(main())
