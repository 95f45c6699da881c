"""Where along a policy's path the mannequin's placement is lost: linear decoding of the neck's position.

    python -m research.placement_decoding CHECKPOINT [--trials 40] [--seed 5000] [--steps 20,40] [--json]

The mannequin lies up to 3 cm and 3° off its nominal place, and the left palm has to come down
within about 2 cm of where the neck is. This drives the policy closed loop (the evaluation's
own control loop, with the drive the checkpoint names) for --trials scenes per evaluation
height and, at each of --steps, asks how precisely the neck's position along the body (x) can
be read, by cross-validated ridge regression, from each stage the information passes through
on its way to the command:

    the left image's pixels, the initial right image's pixels (the inputs);
    the left attention points now and their history so far, the right attention points;
    the LSTM state (h, and h with c); the command (14 joint targets).

Each value is the RMSE in cm of the held-out predictions (5 folds over scenes, the ridge
penalty the one of a fixed grid that predicts best; on our policies it mostly comes out at the
grid's lowest, i.e. near least squares, and for the pixels near the minimum-norm fit). The bed
height alone is the reference of a stage that carries nothing (≈ the neck's own spread). A
stage that decodes worse than the one before it has lost some of the placement there for a
linear reader; a nonlinear one might read more, so each value bounds the best reader's error
from above (the stage carries at least that much). No error bar is computed: treat differences
of a few hundredths of a cm with caution.

Beside it, the outcome on the same scenes: where the left palm is along the body when it
first comes within 12 cm of the mattress (the rule of `research.placement_tracking`), as the slope
of palm on neck position and the palm's scatter about that line.
"""
from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from pydantic import BaseModel  # noqa: E402

from studio.commands.options import drive_settings_from  # noqa: E402
from research.placement_tracking import DESCENT_HEIGHT_M, landing_step  # noqa: E402
from research.placement_tracking import MAX_STEPS as LANDING_STEPS  # noqa: E402
from studio.evaluation.runner import DEFAULT_EVAL_HEIGHTS_CM, PolicySpec, drive, make_source  # noqa: E402
from studio.evaluation.scenes import trial_seed  # noqa: E402
from studio.sim.types import Observation  # noqa: E402

DEFAULT_STEPS = (20, 40)
FOLDS = 5
RIDGE_PENALTIES = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 1e2, 1e3, 1e4, 1e5)

# stage name -> what it is read from, in the order the information passes through them
STAGES: dict[str, str] = {
    "left_pixels": "the left eye image I_l(t), 64x64x3 pixels",
    "right_pixels_0": "the initial right eye image I_r(0)",
    "left_points": "the 5 left attention points f(t)",
    "left_points_history": "the left attention points f(0..t)",
    "right_points": "the 5 right attention points of I_r(0)",
    "lstm_h": "the LSTM's h(t)",
    "lstm_hc": "the LSTM's h(t) and c(t)",
    "command": "the 14 joint targets y_J(t)",
    "bed_height_only": "the bed height alone (carries nothing: the reference)",
}


class StageDecoding(BaseModel):
    rmse_cm: float
    ridge_penalty: float


class Landing(BaseModel):
    """The left palm against the neck along the body when it first comes low (see the module docstring)."""
    scenes: int  # those whose palm came that low within the steps recorded
    slope: float  # of palm on neck position (1: follows the mannequin; 0: the same place every time)
    scatter_cm: float  # standard deviation of the palm about that line


class DecodingReport(BaseModel):
    checkpoint: str
    scenes: int
    neck_x_spread_cm: float  # the standard deviation of what is decoded
    steps: dict[int, dict[str, StageDecoding]]  # step -> stage -> decoding
    landing: Landing | None  # None: fewer than 3 palms came low


def ridge_cv_rmse(features: np.ndarray, target: np.ndarray, folds: int = FOLDS,
                  penalties: Sequence[float] = RIDGE_PENALTIES, seed: int = 0) -> tuple[float, float]:
    """(RMSE of held-out predictions, its penalty) for ridge regression of ``target [n]`` on
    ``features [n, ...]``, the best penalty of ``penalties``; features standardised on each training fold."""
    x = np.asarray(features, dtype=np.float64).reshape(len(target), -1)
    y = np.asarray(target, dtype=np.float64)
    if len(y) < 2 * folds:
        raise ValueError(f"{len(y)} scenes are too few for {folds}-fold cross-validation (need {2 * folds})")
    fold = np.random.default_rng(seed).permutation(len(y)) % folds
    best: tuple[float, float] | None = None
    for penalty in penalties:
        predicted = np.empty_like(y)
        for f in range(folds):
            train, test = fold != f, fold == f
            mean, scale = x[train].mean(0), x[train].std(0) + 1e-6
            a, b = (x[train] - mean) / scale, (x[test] - mean) / scale
            offset = y[train].mean()
            if a.shape[1] > a.shape[0]:  # more features than scenes: the dual (kernel) form
                alpha = np.linalg.solve(a @ a.T + penalty * np.eye(len(a)), y[train] - offset)
                predicted[test] = b @ (a.T @ alpha) + offset
            else:
                w = np.linalg.solve(a.T @ a + penalty * np.eye(a.shape[1]), a.T @ (y[train] - offset))
                predicted[test] = b @ w + offset
        rmse = float(np.sqrt(np.mean((predicted - y) ** 2)))
        if best is None or rmse < best[0]:
            best = (rmse, float(penalty))
    return best


def record(checkpoint: str, trials: int, seed: int, last_step: int, landing_steps: int = 0,
           on_trial: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Drive ``checkpoint`` for ``trials`` scenes per evaluation height: each stage's values at
    steps 0..last_step, and the neck and left palm at every step driven (at least ``landing_steps``)."""
    import torch

    from studio.sim import World, WorldConfig
    from studio.sim.world import MannequinPlacement

    torch.set_num_threads(1)
    # driven as `studio eval` drives it with no drive option given: as the checkpoint names
    settings = drive_settings_from(None, [checkpoint])
    spec = PolicySpec(kind="checkpoint", checkpoint=checkpoint, **settings.drive_options())
    world = World(WorldConfig())
    rows: dict[str, list] = {k: [] for k in ("bed_height_cm", "neck_x_m", "left_palm_m", "left_pixels",
                                            "right_pixels_0", "left_points", "right_points", "lstm_h", "lstm_c",
                                            "command")}
    try:
        for height_cm in DEFAULT_EVAL_HEIGHTS_CM:
            for trial in range(trials):
                s = trial_seed(seed, height_cm, trial)
                observation = world.reset(bed_height_cm=height_cm, placement=MannequinPlacement.sample(s))
                source = make_source(spec, world, s)
                per_step: dict[str, list] = {k: [] for k in ("left_pixels", "left_points", "lstm_h", "lstm_c",
                                                             "command")}

                def keep(step: int, read: Observation) -> None:
                    if step > last_step:
                        return
                    decided = source.last_step
                    h, c = source.runner.recurrent_state
                    per_step["left_pixels"].append(read.left_image.copy())
                    per_step["left_points"].append(decided.points_current_px.ravel())
                    per_step["lstm_h"].append(h.reshape(-1).numpy().copy())
                    per_step["lstm_c"].append(c.reshape(-1).numpy().copy())
                    per_step["command"].append(decided.joint_targets_rad.copy())

                traj = drive(world, source, observation, max(last_step + 1, landing_steps), on_step=keep)
                for k, v in per_step.items():
                    rows[k].append(np.array(v))
                rows["neck_x_m"].append(np.array(traj.neck_m)[:, 0])
                rows["left_palm_m"].append(np.array(traj.left_palm_m))
                rows["bed_height_cm"].append(height_cm)
                rows["right_pixels_0"].append(observation.right_image.copy())
                rows["right_points"].append(source.last_step.points_right_px.ravel())
                if on_trial:
                    on_trial(len(rows["bed_height_cm"]))
    finally:
        world.close()
    return {k: np.array(v) for k, v in rows.items()}


def stage_features(rec: dict[str, np.ndarray], step: int) -> dict[str, np.ndarray]:
    """Each stage's values at ``step``, one row per scene (the keys of :data:`STAGES`)."""
    return {
        "left_pixels": rec["left_pixels"][:, step],
        "right_pixels_0": rec["right_pixels_0"],
        "left_points": rec["left_points"][:, step],
        "left_points_history": rec["left_points"][:, :step + 1],
        "right_points": rec["right_points"],
        "lstm_h": rec["lstm_h"][:, step],
        "lstm_hc": np.concatenate([rec["lstm_h"][:, step], rec["lstm_c"][:, step]], axis=1),
        "command": rec["command"][:, step],
        "bed_height_only": rec["bed_height_cm"][:, None],
    }


def landing(rec: dict[str, np.ndarray]) -> Landing | None:
    """Palm against neck along the body at each scene's landing step (``research.placement_tracking.landing_step``)
    (None: fewer than 3 scenes got there)."""
    palm, neck = [], []
    for i, height_cm in enumerate(rec["bed_height_cm"]):
        t = landing_step(rec["left_palm_m"][i], height_cm / 100.0)
        if t is not None:
            palm.append(rec["left_palm_m"][i, t, 0])
            neck.append(rec["neck_x_m"][i, t])
    if len(palm) < 3:
        return None
    fit = np.polyfit(neck, palm, 1)
    scatter = np.std(np.asarray(palm) - np.polyval(fit, neck))
    return Landing(scenes=len(palm), slope=round(float(fit[0]), 3), scatter_cm=round(100 * float(scatter), 3))


def decode(rec: dict[str, np.ndarray], steps: Sequence[int], checkpoint: str) -> DecodingReport:
    """Decode the neck's x at each of ``steps`` from every stage (see the module docstring)."""
    out: dict[int, dict[str, StageDecoding]] = {}
    for step in steps:
        target = rec["neck_x_m"][:, step]
        out[step] = {}
        for name, features in stage_features(rec, step).items():
            rmse_m, penalty = ridge_cv_rmse(features, target)
            out[step][name] = StageDecoding(rmse_cm=round(100 * rmse_m, 3), ridge_penalty=penalty)
    spread_cm = 100 * float(np.std(rec["neck_x_m"][:, steps[0]]))
    return DecodingReport(checkpoint=checkpoint, scenes=len(rec["bed_height_cm"]),
                          neck_x_spread_cm=round(spread_cm, 3), steps=out, landing=landing(rec))


def _steps(text: str) -> tuple[int, ...]:
    try:
        steps = tuple(sorted({int(s) for s in text.split(",") if s.strip()}))
    except ValueError:
        raise argparse.ArgumentTypeError(f"steps must be whole numbers separated by commas, got {text!r}") from None
    if not steps or steps[0] < 0 or steps[-1] > 259:
        raise argparse.ArgumentTypeError(f"steps must lie in 0..259, got {text!r}")
    return steps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", help="a policy checkpoint (.pt)")
    ap.add_argument("--trials", type=int, default=40, help="scenes per evaluation height (default 40)")
    ap.add_argument("--seed", type=int, default=5000, help="scene seed (default 5000: not an eval seed)")
    ap.add_argument("--steps", type=_steps, default=DEFAULT_STEPS, help="control steps to decode at (default 20,40)")
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    args = ap.parse_args(argv)
    scenes = args.trials * len(DEFAULT_EVAL_HEIGHTS_CM)
    if scenes < 2 * FOLDS:
        ap.error(f"--trials {args.trials} gives {scenes} scenes; {FOLDS}-fold cross-validation needs {2 * FOLDS}")
    from policy.checkpoint import CheckpointError, load_checkpoint

    try:
        load_checkpoint(args.checkpoint)
    except CheckpointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rec = record(args.checkpoint, args.trials, args.seed, max(args.steps), landing_steps=LANDING_STEPS,
                 on_trial=lambda n: print(f"\r{n}/{scenes} scenes", end="", file=sys.stderr, flush=True))
    print(file=sys.stderr)
    report = decode(rec, args.steps, args.checkpoint)
    if args.json:
        print(report.model_dump_json())
        return 0
    print(f"{report.checkpoint}: {report.scenes} scenes; neck along the body spread {report.neck_x_spread_cm:.2f} cm")
    print("RMSE (cm) of the neck's x decoded from" + "".join(f"{'step ' + str(s):>10}" for s in args.steps))
    for name, what in STAGES.items():
        print(f"  {what:<58}" + "".join(f"{report.steps[s][name].rmse_cm:>10.2f}" for s in args.steps))
    if report.landing is None:
        print(f"fewer than 3 left palms came within {100 * DESCENT_HEIGHT_M:.0f} cm of the mattress by step "
              f"{LANDING_STEPS - 1}")
    else:
        print(f"left palm on the neck when it first comes within {100 * DESCENT_HEIGHT_M:.0f} cm of the mattress "
              f"({report.landing.scenes} scenes): slope {report.landing.slope:.2f}, "
              f"scatter {report.landing.scatter_cm:.2f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
