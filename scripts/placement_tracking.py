"""How far a policy's left hand follows the mannequin's displacement on its way down.

    python scripts/placement_tracking.py CHECKPOINT|scripted [--trials 6] [--seed 2000] [drive options]

The mannequin lies up to 3 cm and 3° off its nominal place in every trial, and the gap under the
neck leaves the hand about 2 cm on either side, so the hand has to come down where the neck
is. For trials at the training heights (59, 65, 71 cm), this drives the policy (the
evaluation's own `drive`) and records, when the left palm first comes within 12 cm of the
mattress (after the first 1.5 s, when it starts above the bed), where it is against where the
neck is (a trial whose palm never comes that low in 8 s is left out and counted in "missed"):
the least-squares slope of palm on neck position (1: follows the mannequin; 0: the same place
every time) and the mean and spread of palm minus neck, along the body (x, + toward the feet) and
across it (y). The scripted demonstrator, which knows the neck, gives a slope of ~1 and a spread of
a few millimetres (its mean: about −1 cm along the body, −28 cm across it, where it comes down
beside the body); a policy's mean against the demonstrator's says where it lands on average.
A checkpoint is driven as `studio eval` drives it, with the same drive options
(`--torque-feedforward right`, `--temporal-ensemble`, `--no-feedforward`).
"""
from __future__ import annotations

import argparse
import json
import os
from collections.abc import Sequence

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from policy.drive import DriveSettings, add_drive_arguments, check_drivable, drive_settings_from  # noqa: E402
from studio.evaluation.runner import KNOWN_BED_HEIGHTS_CM, PolicySpec, drive, make_source  # noqa: E402
from studio.evaluation.scenes import trial_seed  # noqa: E402
from studio.sim import World, WorldConfig  # noqa: E402
from studio.sim.world import MannequinPlacement  # noqa: E402

DESCENT_HEIGHT_M = 0.12
DESCENT_FROM_STEP = 31  # the palm starts above the bed: its first 1.5 s do not count
MAX_STEPS = 160


def landing_step(left_palm_m: Sequence[np.ndarray], bed_m: float) -> int | None:
    """The first step in DESCENT_FROM_STEP..MAX_STEPS − 1 with the left palm within
    DESCENT_HEIGHT_M of the mattress (None: it never comes that low in the steps given)."""
    return next((t for t in range(DESCENT_FROM_STEP, min(MAX_STEPS, len(left_palm_m)))
                 if left_palm_m[t][2] - bed_m < DESCENT_HEIGHT_M), None)


def measure(policy: str, trials: int, seed: int, settings: DriveSettings | None = None) -> dict:
    """Drive ``trials`` scenes per training height and fit palm on neck where the palm lands
    (see the module's docstring); ``settings`` shape a checkpoint's commands (refused for
    ``scripted``, which has none to shape)."""
    import torch

    settings = settings or DriveSettings()
    if policy == "scripted" and settings.shaped:
        raise SystemExit("drive options shape a checkpoint's predictions; the scripted demonstrator has none")
    if policy != "scripted":
        from policy.exceptions import PolicyError

        if not os.path.isfile(policy):
            raise SystemExit(f"checkpoint not found: {policy}")
        try:
            check_drivable(settings, [policy])
        except (ValueError, PolicyError) as e:  # as studio eval refuses them
            raise SystemExit(str(e)) from None
    torch.set_num_threads(1)
    spec = (PolicySpec(kind="scripted") if policy == "scripted"
            else PolicySpec(kind="checkpoint", checkpoint=policy, **settings.drive_options()))
    world = World(WorldConfig())
    neck, palm = [], []
    for height_cm in KNOWN_BED_HEIGHTS_CM:
        for trial in range(trials):
            s = trial_seed(seed, height_cm, trial)
            obs = world.reset(bed_height_cm=height_cm, placement=MannequinPlacement.sample(s))
            traj = drive(world, make_source(spec, world, s), obs, MAX_STEPS)
            bed_m = world.truth().bed_height_m
            t = landing_step(traj.left_palm_m, bed_m)
            if t is not None:
                neck.append(traj.neck_m[t][:2])
                palm.append(traj.left_palm_m[t][:2])
    world.close()
    neck_m, palm_m = np.array(neck), np.array(palm)
    if len(neck_m) < 2:
        raise SystemExit(f"only {len(neck_m)} trial(s) came within {DESCENT_HEIGHT_M * 100:.0f} cm of the mattress")
    out = {"policy": policy, "trials": len(neck_m), "missed": trials * len(KNOWN_BED_HEIGHTS_CM) - len(neck_m)}
    if settings.shaped:
        out["drive"] = settings.model_dump()
    for axis, name in ((0, "along_body_x"), (1, "across_y")):
        slope = float(np.polyfit(neck_m[:, axis], palm_m[:, axis], 1)[0])
        out[name] = {"slope": round(slope, 2),
                     "neck_spread_cm": round(100 * float(np.std(neck_m[:, axis])), 2),
                     "palm_minus_neck_mean_cm": round(100 * float(np.mean(palm_m[:, axis] - neck_m[:, axis])), 2),
                     "palm_minus_neck_spread_cm": round(100 * float(np.std(palm_m[:, axis] - neck_m[:, axis])), 2)}
    return out


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy", help="a checkpoint (.pt) or 'scripted'")
    ap.add_argument("--trials", type=int, default=6, help="per training height")
    ap.add_argument("--seed", type=int, default=2000)
    add_drive_arguments(ap)
    args = ap.parse_args(argv)
    try:
        settings = drive_settings_from(args)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    print(json.dumps(measure(args.policy, args.trials, args.seed, settings)))


if __name__ == "__main__":
    main()
