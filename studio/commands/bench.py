"""`studio bench sim|teleop|policy|library|autonomy|ik --json`: each prints one JSON object on stdout.

``studio bench teleop --during-training`` measures teleoperation while a training job runs beside
the server (the JSON says ``"job": "train"`` and how much slower its epochs ran).
``studio bench policy --eipl DIR`` also times EIPL's own SARNN loop from a checkout of it, right
after ours with the same threads (``"eipl"``, ``"epoch_speedup_vs_eipl"``, ``"infer_p99_speedup_vs_eipl"``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from studio.commands.exceptions import CommandError
from studio.commands.options import seed_number


def _sim(args: argparse.Namespace) -> dict:
    from studio.bench.sim import run

    return run(seed=args.seed)


def _teleop(args: argparse.Namespace) -> dict:
    from studio.bench.teleop import run, run_rates

    if args.rate_hz is not None:
        return run_rates(args.rate_hz, json_output=args.json)
    return run(json_output=args.json, during_training=args.during_training)


def _rates(text: str) -> list[float]:
    try:
        rates = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"rates are numbers in Hz separated by commas, got {text!r}") from None
    if not rates or not all(0.0 < r <= 1000.0 for r in rates):
        raise argparse.ArgumentTypeError(f"each rate is above 0 and at most 1000 Hz, got {text!r}")
    return rates


def _policy(args: argparse.Namespace) -> dict | None:
    from policy import distributed
    from studio.bench.policy import benchmark, benchmark_distributed

    from policy.device import resolve_device
    from policy.exceptions import PolicyError

    try:
        device = resolve_device(args.device, local_rank=distributed.local_rank())
    except (ValueError, PolicyError) as exc:
        raise CommandError(str(exc)) from exc
    if args.eipl is not None and device.type != "cpu":
        raise CommandError("--eipl compares CPU training: EIPL's loop is timed on the CPU (leave out --device)")
    ranks = distributed.from_env(device)  # under torchrun: the epoch time over its processes
    if ranks.distributed:
        if args.eipl is not None:
            raise CommandError("--eipl is for one process: run `studio bench policy --eipl DIR` without torchrun")
        return benchmark_distributed(ranks, seed=args.seed, device=device)
    if args.eipl is not None:
        from studio.bench.eipl import EiplNotFound, load_eipl, time_eipl

        try:
            eipl_classes = load_eipl(args.eipl)  # a bad folder is refused before anything is timed
        except EiplNotFound as exc:
            raise CommandError(str(exc)) from exc
    result = benchmark(seed=args.seed, device=device)
    if args.eipl is not None:  # right after ours, with the threads ours ran fastest with
        eipl = time_eipl(eipl_classes, epochs=3, seed=args.seed, threads=result["threads"])
        result["eipl"] = eipl
        result["epoch_speedup_vs_eipl"] = round(eipl["epoch_s"] / result["epoch_s"], 2)
        result["infer_p99_speedup_vs_eipl"] = round(eipl["infer_ms_p99"] / result["infer_ms_p99"], 2)
    return result


def _library(args: argparse.Namespace) -> dict:
    from studio.bench.library import run

    return run(seed=args.seed, json_output=args.json)


def _autonomy(args: argparse.Namespace) -> dict:
    from studio.bench.autonomy import run

    return run(json_output=args.json)


def _ik(args: argparse.Namespace) -> dict:
    from studio.bench.ik import run

    return run(seed=args.seed)


# benchmark -> what measures it (each module is imported only when its benchmark runs)
BENCHES = {"sim": _sim, "teleop": _teleop, "policy": _policy, "library": _library, "autonomy": _autonomy,
           "ik": _ik}
#: the benchmarks that can run beside a training job
DURING_TRAINING = frozenset({"teleop"})


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("which", choices=sorted(BENCHES), help="what to measure")
    parser.add_argument("--json", action="store_true", help="print one JSON object (the default output)")
    parser.add_argument("--seed", type=seed_number, default=0)
    parser.add_argument("--during-training", action="store_true",
                        help="teleop only: measure while a training job runs on the same machine, and how much "
                             "slower its epochs get (about a minute more)")
    parser.add_argument("--device", default=None, metavar="auto|cpu|cuda",
                        help="policy only: where training is timed (default cpu; auto: a GPU where there is one)")
    parser.add_argument("--eipl", type=Path, default=None, metavar="DIR",
                        help="policy only: also time EIPL's own SARNN training loop from this checkout of "
                             "ogata-lab/eipl, same data shape and threads, and print the speed-ups")
    parser.add_argument("--rate-hz", type=_rates, default=None, metavar="R[,R...]",
                        help="teleop only: the pose stream's rates to measure, one row each (e.g. 30,60,120,240)")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    if args.during_training and args.which not in DURING_TRAINING:
        raise CommandError(f"--during-training is for `studio bench teleop`, not `studio bench {args.which}`")
    if args.rate_hz is not None and (args.which != "teleop" or args.during_training):
        raise CommandError("--rate-hz is for `studio bench teleop` without --during-training")
    if args.eipl is not None and args.which != "policy":
        raise CommandError(f"--eipl is for `studio bench policy`, not `studio bench {args.which}`")
    if args.device is not None and args.which != "policy":
        raise CommandError(f"--device is for `studio bench policy`, not `studio bench {args.which}`")
    args.device = args.device or "cpu"
    from policy.model.cpu import host_features

    result = BENCHES[args.which](args)
    if result is None:
        return 0  # a data-parallel process other than rank 0: rank 0 prints
    result["host"] = host_features()  # an AVX2-only host and an AMX one give different figures
    print(json.dumps(result, indent=None if args.json else 2))
    return 0
