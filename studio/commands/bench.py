"""`studio bench sim|teleop|policy --json`: each prints one JSON object on stdout."""

from __future__ import annotations

import argparse
import importlib
import json

# benchmark -> module with run(args) -> dict
BENCHES = {
    "sim": "studio.bench.sim",
    "teleop": "studio.bench.teleop",
    "policy": "policy.bench",
}


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("which", choices=sorted(BENCHES), help="what to measure")
    parser.add_argument("--json", action="store_true", help="print one JSON object (the default output)")
    parser.add_argument("--seed", type=int, default=0)
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from policy.model.cpu import host_features

    result = importlib.import_module(BENCHES[args.which]).run(args)
    result["host"] = host_features()  # an AVX2-only host and an AMX one give different figures
    print(json.dumps(result, indent=None if args.json else 2))
    return 0
