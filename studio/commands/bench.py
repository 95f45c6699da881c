"""`studio bench sim|teleop|policy --json`: each prints one JSON object on stdout."""

from __future__ import annotations

import argparse
import json


def _sim(args: argparse.Namespace) -> dict:
    from studio.bench.sim import run

    return run(seed=args.seed)


def _teleop(args: argparse.Namespace) -> dict:
    from studio.bench.teleop import run

    return run(json_output=args.json)


def _policy(args: argparse.Namespace) -> dict:
    from studio.bench.policy import benchmark

    return benchmark(seed=args.seed)


# benchmark -> what measures it (each module is imported only when its benchmark runs)
BENCHES = {"sim": _sim, "teleop": _teleop, "policy": _policy}


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("which", choices=sorted(BENCHES), help="what to measure")
    parser.add_argument("--json", action="store_true", help="print one JSON object (the default output)")
    parser.add_argument("--seed", type=int, default=0)
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from policy.model.cpu import host_features

    result = BENCHES[args.which](args)
    result["host"] = host_features()  # an AVX2-only host and an AMX one give different figures
    print(json.dumps(result, indent=None if args.json else 2))
    return 0
