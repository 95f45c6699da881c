"""How far a policy's left hand follows the mannequin's displacement on its way down.

    python -m research.placement_tracking CHECKPOINT|scripted [--trials 6] [--seed 2000] [drive options]
        [--right-dx-gain G | --freeze-right-points] [--calibration-scenes 40]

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

Which input the palm follows: the policy sees the right image once, I_r(0), as five attention
points. `--freeze-right-points` replaces them in every trial by their mean over calibration scenes
(the scene's own left images still come in); `--right-dx-gain G` scales only their along-body
part: fitted on calibration scenes with known placements (none of them a measured trial's), a
linear read-out gives dx̂ from the points and a linear forward map the points' change per metre
of dx, u; the LSTM then gets p + (G − 1)·u·(dx̂ − mean dx) — 1 leaves them, 0 takes the
placement along the body out of them, 2 doubles it. The JSON then says so under
"right_points" (with the read-out's held-out error).
"""
from __future__ import annotations

import argparse
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from policy.checkpoint import check_drivable  # noqa: E402
from policy.drive import DriveSettings  # noqa: E402
from studio.commands.options import add_drive_arguments, drive_settings_from  # noqa: E402
from studio.evaluation.runner import (DEFAULT_EVAL_HEIGHTS_CM, KNOWN_BED_HEIGHTS_CM, PolicySpec, drive,  # noqa: E402
                                      make_source)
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


CALIBRATION_SEED = 7_000_000  # calibration scenes are seeded from here: none is a measured trial's


@dataclass(frozen=True)
class RightViewCalibration:
    """How the right image's attention points of I_r(0) move with the mannequin's placement,
    fitted by least squares on scenes whose placement is known.

    Attributes:
        mean_points: ``[2K]`` the points' mean over the calibration scenes (x, y per point, 0–1).
        dx_direction: ``[2K]`` u, the points' change per metre of dx (the forward map's dx column,
            dy, yaw and the bed height fitted beside it).
        readout: ``[1 + 2K]`` intercept and weights of dx̂ (metres) read linearly from the points.
        mean_dx_m: The calibration scenes' mean dx.
        readout_rms_cm: The read-out's error on half the scenes when fitted on the other half.
    """

    mean_points: np.ndarray
    dx_direction: np.ndarray
    readout: np.ndarray
    mean_dx_m: float
    readout_rms_cm: float

    @classmethod
    def fit(cls, points: np.ndarray, placements: np.ndarray) -> "RightViewCalibration":
        """``points`` ``[N, 2K]``; ``placements`` ``[N, 4]``: dx, dy (m), yaw (rad), bed height (m)."""
        points, placements = np.asarray(points, np.float64), np.asarray(placements, np.float64)
        n = len(points)
        if n < 2 * (points.shape[1] + 1):
            raise ValueError(f"{n} calibration scenes are too few to fit {points.shape[1]} point coordinates")
        forward = np.linalg.lstsq(np.c_[np.ones(n), placements], points, rcond=None)[0]
        design = np.c_[np.ones(n), points]
        readout = np.linalg.lstsq(design, placements[:, 0], rcond=None)[0]
        half = np.linalg.lstsq(design[::2], placements[::2, 0], rcond=None)[0]
        rms_m = float(np.sqrt(np.mean((design[1::2] @ half - placements[1::2, 0]) ** 2)))
        return cls(mean_points=points.mean(axis=0), dx_direction=forward[1], readout=readout,
                   mean_dx_m=float(placements[:, 0].mean()), readout_rms_cm=100 * rms_m)

    def dx_gain(self, gain: float) -> Callable[[np.ndarray], np.ndarray]:
        """Points ``[2K]`` → p + (gain − 1)·u·(dx̂ − mean dx): the along-body part scaled by ``gain``."""
        def edit(flat: np.ndarray) -> np.ndarray:
            dx_hat = self.readout[0] + self.readout[1:] @ flat
            return flat + (gain - 1.0) * self.dx_direction * (dx_hat - self.mean_dx_m)
        return edit

    def frozen(self) -> Callable[[np.ndarray], np.ndarray]:
        """Points ``[2K]`` → their calibration mean, whatever the scene."""
        return lambda flat: self.mean_points.copy()


def calibrate_right_view(checkpoint: str, scenes_per_height: int = 40) -> RightViewCalibration:
    """The checkpoint's right attention points of I_r(0) at ``scenes_per_height`` placements at
    each of the six evaluation heights, fitted as :class:`RightViewCalibration`."""
    from policy.infer import PolicyRunner

    runner = PolicyRunner.load(checkpoint)  # its numerics (bf16 convolutions where trained so) as driven
    world = World(WorldConfig())
    points, placements = [], []
    for height_cm in DEFAULT_EVAL_HEIGHTS_CM:
        for i in range(scenes_per_height):
            placement = MannequinPlacement.sample(CALIBRATION_SEED + 1000 * int(height_cm) + i)
            runner.reset(world.reset(bed_height_cm=height_cm, placement=placement))
            points.append(runner.right_points.reshape(-1).double().numpy())
            placements.append([placement.dx_m, placement.dy_m, placement.dyaw_rad, height_cm / 100.0])
    world.close()
    return RightViewCalibration.fit(np.array(points), np.array(placements))


def as_points_transform(edit: Callable[[np.ndarray], np.ndarray]):
    """A flat-points edit as a :attr:`policy.infer.PolicyRunner.right_points_transform` (``[K, 2]`` tensors)."""
    import torch

    def transform(points):
        flat = points.reshape(-1).double().numpy()
        return torch.from_numpy(edit(flat)).to(points.dtype).reshape(points.shape)
    return transform


@dataclass(frozen=True)
class RightPointsEdit:
    """What ``--right-dx-gain G`` / ``--freeze-right-points`` ask: ``dx_gain`` G, or ``freeze``."""

    dx_gain: float | None = None
    freeze: bool = False
    scenes_per_height: int = 40

    def __post_init__(self) -> None:
        if (self.dx_gain is None) == (not self.freeze):
            raise ValueError("give a dx gain or freeze, not both or neither")
        if self.dx_gain is not None and not (np.isfinite(self.dx_gain) and self.dx_gain >= 0):
            raise ValueError(f"--right-dx-gain: the gain must be a finite number >= 0, got {self.dx_gain}")
        if self.scenes_per_height < 4:
            raise ValueError(f"--calibration-scenes: at least 4 per height, got {self.scenes_per_height}")


def measure(policy: str, trials: int, seed: int, settings: DriveSettings | None = None,
            right_edit: RightPointsEdit | None = None) -> dict:
    """Drive ``trials`` scenes per training height and fit palm on neck where the palm lands
    (see the module's docstring); ``settings`` shape a checkpoint's commands and ``right_edit``
    edits its right attention points — both refused for ``scripted``, which has neither."""
    import torch

    settings = settings or DriveSettings()
    if policy == "scripted" and (settings.shaped or right_edit is not None):
        raise SystemExit("drive options and right-point edits change a checkpoint's commands; "
                         "the scripted demonstrator has none")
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
    edit = note = None
    if right_edit is not None:
        cal = calibrate_right_view(policy, right_edit.scenes_per_height)
        edit = as_points_transform(cal.frozen() if right_edit.freeze else cal.dx_gain(right_edit.dx_gain))
        note = {"edit": "frozen" if right_edit.freeze else "dx_gain", "dx_gain": right_edit.dx_gain,
                "calibration_scenes": right_edit.scenes_per_height * len(DEFAULT_EVAL_HEIGHTS_CM),
                "dx_readout_rms_cm": round(cal.readout_rms_cm, 2)}
    world = World(WorldConfig())
    neck, palm = [], []
    for height_cm in KNOWN_BED_HEIGHTS_CM:
        for trial in range(trials):
            s = trial_seed(seed, height_cm, trial)
            obs = world.reset(bed_height_cm=height_cm, placement=MannequinPlacement.sample(s))
            source = make_source(spec, world, s)
            if edit is not None:
                source.runner.right_points_transform = edit
            traj = drive(world, source, obs, MAX_STEPS)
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
    if note is not None:
        out["right_points"] = note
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
    edits = ap.add_mutually_exclusive_group()
    edits.add_argument("--right-dx-gain", type=float, default=None, metavar="G",
                       help="scale the along-body part of the right attention points by G (1: as they are)")
    edits.add_argument("--freeze-right-points", action="store_true",
                       help="give the policy the calibration scenes' mean right points in every trial")
    ap.add_argument("--calibration-scenes", type=int, default=40, metavar="N",
                    help="calibration scenes per evaluation height for the right-point edits (default 40)")
    add_drive_arguments(ap)
    args = ap.parse_args(argv)
    from policy.exceptions import PolicyError

    own = [args.policy] if args.policy != "scripted" and os.path.isfile(args.policy) else []
    try:
        settings = drive_settings_from(args, own)  # an option not given: the checkpoint's own
    except (ValueError, PolicyError) as e:
        raise SystemExit(str(e)) from None
    right_edit = None
    if args.right_dx_gain is not None or args.freeze_right_points:
        try:
            right_edit = RightPointsEdit(dx_gain=args.right_dx_gain, freeze=args.freeze_right_points,
                                         scenes_per_height=args.calibration_scenes)
        except ValueError as e:
            raise SystemExit(str(e)) from None
    out = measure(args.policy, args.trials, args.seed, settings, right_edit)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
