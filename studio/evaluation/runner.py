"""Closed-loop evaluation: trials over bed heights, in parallel worker processes.

Each trial resets the world at one bed height with the mannequin displaced a little
(seeded), lets the source drive it for one episode through :class:`ControlLoop` (the normal
command path) and judges the trajectory with :func:`studio.evaluation.success.judge`.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Literal

from pydantic import BaseModel

from policy.drive import DriveSettings
from studio.control.loop import ControlLoop
from studio.evaluation.scenes import SceneDraw
from studio.evaluation.success import Trajectory, TrialVerdict, judge
from studio.sim.types import Observation
from studio.sim.world import PLACEMENT_XY_M, MannequinPlacement, World, WorldConfig
from studio.control.source import CommandSource
from studio.teleop.perturbed import NoiseSettings

KNOWN_BED_HEIGHTS_CM = (59.0, 65.0, 71.0)
UNKNOWN_BED_HEIGHTS_CM = (56.0, 62.0, 68.0)
DEFAULT_EVAL_HEIGHTS_CM = (56.0, 59.0, 62.0, 65.0, 68.0, 71.0)
EPISODE_STEPS = 260


class PolicySpec(NoiseSettings, DriveSettings):
    """Which source drives the trials: the scripted demonstrator or a trained checkpoint.

    A checkpoint is driven as :class:`~policy.drive.DriveSettings` say (velocity feed-forward on
    by default, temporal ensembling and torque feed-forward off); the scripted source ignores them."""

    kind: Literal["scripted", "checkpoint"]
    checkpoint: str | None = None
    #: more checkpoints driving with ``checkpoint``: the command is the mean of theirs
    #: (:class:`policy.infer.EnsembleSource`)
    ensemble: tuple[str, ...] = ()
    # noise_rad, noise_tau_s (NoiseSettings): push every joint target off by a seeded, slowly
    # wandering perturbation (0: none): how well the source steers back


class TrialResult(BaseModel):
    policy: str
    bed_height_cm: float
    trial: int
    seed: int
    #: the range the mannequin's placement was drawn in (``--placement-cm``; files without it: 3 cm)
    placement_xy_m: float = PLACEMENT_XY_M
    verdict: TrialVerdict
    #: per control step (the plots of SPEC §10 and research tools read them)
    left_hand_height_m: list[float]
    wrist_torque_nm: list[float]
    #: SKNet's branch weights a and b = 1 - a per control step and modality (``{"angle": [..],
    #: "torque": [..]}``, rounded to 1e-4); None for a source without them (scripted, baseline)
    sk_a: dict[str, list[float]] | None = None
    sk_b: dict[str, list[float]] | None = None


class HeightResult(BaseModel):
    """One row of the success table (the JSON contract of `studio eval --json`)."""

    bed_height_cm: float
    known: bool
    trials: int
    reaching_success: int
    lifting_success: int


class EvalReport(BaseModel):
    policy: str
    results: list[HeightResult]
    #: set only when the trials were pushed off (``--noise-rad``); left out of the JSON otherwise
    command_noise: NoiseSettings | None = None
    #: set only when a checkpoint was driven other than by default (``--temporal-ensemble``,
    #: ``--torque-feedforward``, ``--no-feedforward``); left out of the JSON otherwise
    drive: DriveSettings | None = None
    #: set only when the trials' scenes were not every draw at ±3 cm (``--min-along-cm``,
    #: ``--along-side``, ``--placement-cm``); left out of the JSON otherwise
    scenes: SceneDraw | None = None


def make_source(spec: PolicySpec, world: World, seed: int) -> CommandSource:
    """The source ``spec`` names for the trial seeded ``seed`` (pushed off if it asks for noise)."""
    return spec.push(_unperturbed_source(spec, world, seed), seed)


def _unperturbed_source(spec: PolicySpec, world: World, seed: int) -> CommandSource:
    if spec.kind == "scripted":
        from studio.teleop.scripted import ScriptedDemonstrator

        return ScriptedDemonstrator(world, seed=seed)
    from policy.infer import EnsembleSource, PolicySource

    members = [PolicySource.from_checkpoint(path, **spec.drive_options())
               for path in (spec.checkpoint, *spec.ensemble)]
    return EnsembleSource(members) if spec.ensemble else members[0]


_WORLD: World | None = None


def _worker_world() -> World:
    global _WORLD
    if _WORLD is None:
        _WORLD = World(WorldConfig())
    return _WORLD


def drive(world: World, source: CommandSource, observation: Observation, steps: int,
          on_step: Callable[[int, Observation], None] | None = None) -> Trajectory:
    """Let ``source`` drive ``world`` from ``observation`` for ``steps`` control steps; the trajectory.

    ``on_step(t, read)``, if given, runs after step t with the observation that step's command
    was computed from (for probes of the source's state at that step)."""
    source.reset(observation)
    loop = ControlLoop(world, observation)
    traj = Trajectory()
    for t in range(steps):
        read = loop.observation
        record = loop.step(source)
        traj.append(record.observation, world.truth())
        if on_step is not None:
            on_step(t, read)
    return traj


def run_trial(spec: PolicySpec, bed_height_cm: float, trial: int, seed: int, steps: int = EPISODE_STEPS,
              world: World | None = None, scenes: SceneDraw | None = None) -> TrialResult:
    """Run and judge one trial: the ``trial``-th scene at the height that ``scenes`` keeps
    (default: every draw, ±3 cm), in a run seeded ``seed``."""
    world = world or _worker_world()
    draw = (scenes or SceneDraw()).model_copy(update={"seed": seed})
    s = draw.scene_seed(bed_height_cm, trial)
    obs = world.reset(bed_height_cm=bed_height_cm, placement=MannequinPlacement.sample(s, xy_m=draw.placement_xy_m))
    source = make_source(spec, world, s)
    weights = _BranchWeights(source)
    traj = drive(world, source, obs, steps, on_step=weights.record)
    verdict = judge(traj)
    return TrialResult(policy=source.name, bed_height_cm=bed_height_cm, trial=trial, seed=s,
                       placement_xy_m=draw.placement_xy_m, verdict=verdict,
                       left_hand_height_m=traj.left_hand_height_m, wrist_torque_nm=traj.wrist_torque_nm,
                       sk_a=weights.series("a"), sk_b=weights.series("b"))


class _BranchWeights:
    """SKNet's a / b per step, read from a policy source's ``last_step`` after each command."""

    def __init__(self, source: CommandSource) -> None:
        self.source = source
        self.steps = 0
        self.a: dict[str, list[float]] = {}
        self.b: dict[str, list[float]] = {}

    def record(self, _t: int, _read: Observation) -> None:
        self.steps += 1
        step = getattr(self.source, "last_step", None)
        if step is None or step.sk_a is None or step.sk_b is None:
            return
        for name, value in step.sk_a.items():
            self.a.setdefault(name, []).append(round(value, 4))
        for name, value in step.sk_b.items():
            self.b.setdefault(name, []).append(round(value, 4))

    def series(self, which: str) -> dict[str, list[float]] | None:
        """The recorded series, or None unless every step reported a / b."""
        found = self.a if which == "a" else self.b
        if not found or any(len(v) != self.steps for v in found.values()):
            return None
        return found


def _run_trial_job(args: tuple) -> TrialResult:
    return run_trial(*args)


def evaluate(spec: PolicySpec, bed_heights_cm: tuple[float, ...] = DEFAULT_EVAL_HEIGHTS_CM, trials: int = 30,
             seed: int = 0, workers: int | None = None, steps: int = EPISODE_STEPS,
             on_trial: Callable[[TrialResult], None] | None = None,
             scenes: SceneDraw | None = None) -> tuple[EvalReport, list[TrialResult]]:
    """Run ``trials`` per bed height (in ``workers`` processes) and tally the success table;
    ``scenes`` picks the trials' scenes (default: every draw, ±3 cm; its seed is ``seed``)."""
    draw = (scenes or SceneDraw()).model_copy(update={"seed": seed})
    jobs = [(spec, float(h), k, seed, steps, None, draw) for h in bed_heights_cm for k in range(trials)]
    workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    results: list[TrialResult] = []
    if workers == 1:
        for job in jobs:
            results.append(_run_trial_job(job))
            if on_trial:
                on_trial(results[-1])
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            for fut in as_completed([pool.submit(_run_trial_job, job) for job in jobs]):
                results.append(fut.result())
                if on_trial:
                    on_trial(results[-1])
    rows = []
    for h in bed_heights_cm:
        mine = [r for r in results if r.bed_height_cm == float(h)]
        rows.append(HeightResult(
            bed_height_cm=float(h), known=float(h) in KNOWN_BED_HEIGHTS_CM, trials=len(mine),
            reaching_success=sum(r.verdict.reaching_success for r in mine),
            lifting_success=sum(r.verdict.lifting_success for r in mine)))
    name = results[0].policy if results else spec.kind
    results.sort(key=lambda r: (r.bed_height_cm, r.trial))
    drive = spec.drive_settings() if spec.kind == "checkpoint" and spec.shaped else None
    scenes_report = draw.draw_settings() if draw.restricted or draw.placement_xy_m != PLACEMENT_XY_M else None
    return EvalReport(policy=name, results=rows, command_noise=spec.push_settings(), drive=drive,
                      scenes=scenes_report), results
