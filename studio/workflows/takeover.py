"""Policy rollouts with takeovers, the scripted demonstrator standing in for the operator (HG-DAgger).

HG-DAgger (Kelly et al., 2019) lets the policy drive and an expert take over when it judges the
policy unsafe; only the expert's steps are imitated (`studio train --imitate operator`). Here
the expert is the scripted demonstrator and its judgement a rule one can state, per scene (bed
height, mannequin placement, seed):

1. **The reference.** The demonstrator does the scene alone; its episode is kept, tagged
   ``relabel-only`` (as ``studio dagger`` keeps its own), and its left palm's path and joint
   states per step are the scene's reference.
2. **The rollout.** The policy drives the same scene as it drives live: an
   :class:`~studio.evaluation.autonomy.AutonomousRun` (hard mode, the normal command path and
   recorder; an ordinary episode of source ``policy``, each step's driver in ``/teleop/input``).
3. **The rule** (:class:`TakeoverRule`). After every step the left palm's distance from the
   reference path — the corridor: the polyline of the reference's palm positions within
   ±:data:`~policy.data.RELABEL_WINDOW_STEPS` steps of now — is measured. Beyond
   ``corridor_m`` (3 cm) the operator takes over: :class:`CorridorOperator` commands, every step,
   the demonstrator's next step from the reference state nearest the robot's (in measured joint
   angles, within the same window: the nearest-state rule the DAgger relabelling uses), in hard
   mode. It hands back once the palm has stayed within ``back_within_m`` (1.5 cm) for
   ``back_after_steps`` (5) steps in a row; otherwise it drives to the end.

The rollout is tagged ``rollout`` (and ``takeover`` when the operator took over), as the live
studio tags its runs, and labelled by the success checker.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field

from policy.checkpoint import checkpoint_hash
from policy.data import RELABEL_ONLY_TAG, RELABEL_WINDOW_STEPS
from policy.data.compensation import compensation_coefficients_rad_per_nm
from policy.drive import DriveSettings
from studio.control.source import CommandSource, LiveSourceInfo
from studio.evaluation.autonomy import AutonomousRun
from studio.evaluation.runner import KNOWN_BED_HEIGHTS_CM
from studio.evaluation.scenes import SceneDraw
from studio.sim.types import Command, ImpedanceMode, Observation, WorldTruth
from studio.sim.world import MannequinPlacement, World, WorldConfig
from studio.teleop.scripted import EPISODE_STEPS, ScriptedDemonstrator
from studio.workflows.demo import record_episode

#: the recorded driver of the stand-in operator's steps (not a policy kind: ``--imitate operator`` learns them)
OPERATOR_SOURCE = "scripted-operator"
ROLLOUT_TAG = "rollout"
TAKEOVER_TAG = "takeover"
#: the palm farther than this from the reference path: the operator takes over
CORRIDOR_M = 0.03
#: ... and hands back once the palm has been within this ...
BACK_WITHIN_M = 0.015
#: ... for this many steps in a row
BACK_AFTER_STEPS = 5


@dataclass
class Reference:
    """The demonstrator's run of a scene, state by state (index k: after k steps; 0: the reset).

    Attributes:
        palm_m: ``[K, 3]`` the left palm's position.
        angles_rad: ``[K, 14]`` measured joint angles.
        torques_nm: ``[K, 14]`` measured joint torques.
        window_steps: How far (steps) from now the path is searched.
    """

    palm_m: np.ndarray
    angles_rad: np.ndarray
    torques_nm: np.ndarray
    window_steps: int = RELABEL_WINDOW_STEPS

    def __post_init__(self) -> None:
        self.palm_m = np.asarray(self.palm_m, dtype=float)
        self.angles_rad = np.asarray(self.angles_rad, dtype=float)
        self.torques_nm = np.asarray(self.torques_nm, dtype=float)
        if not len(self.palm_m) == len(self.angles_rad) == len(self.torques_nm) >= 2:
            raise ValueError("a reference needs at least two states, as many palm positions as joint states")

    def _window(self, step: int, last: int) -> tuple[int, int]:
        step = min(max(int(step), 0), last)
        return max(0, step - self.window_steps), min(last, step + self.window_steps)

    def distance_m(self, step: int, palm_m: np.ndarray) -> float:
        """The palm's distance from the reference path near ``step``: to the nearest of its
        segments between states within ±``window_steps`` of it."""
        lo, hi = self._window(step, len(self.palm_m) - 1)
        a, b = self.palm_m[lo:hi], self.palm_m[lo + 1:hi + 1]
        ab = b - a
        length2 = np.einsum("ij,ij->i", ab, ab)
        s = np.clip(np.einsum("ij,ij->i", np.asarray(palm_m, dtype=float) - a, ab) / np.maximum(length2, 1e-12), 0, 1)
        return float(np.min(np.linalg.norm(a + s[:, None] * ab - palm_m, axis=1)))

    def nearest(self, step: int, angles_rad: np.ndarray) -> int:
        """The reference state nearest ``angles_rad`` within ±``window_steps`` of ``step``, among
        those with a next one (as :func:`policy.data.relabel.nearest_demonstrated_states`)."""
        lo, hi = self._window(step, len(self.angles_rad) - 2)
        return lo + int(np.argmin(np.linalg.norm(self.angles_rad[lo:hi + 1] - angles_rad, axis=1)))

    def next_targets_rad(self, step: int, angles_rad: np.ndarray) -> np.ndarray:
        """The hard-mode command that holds the reference's next state after the nearest one:
        its angles plus torque / K_hard at every joint (so the demonstrated load is held too)."""
        n = self.nearest(step, angles_rad) + 1
        return self.angles_rad[n] + compensation_coefficients_rad_per_nm("all") * self.torques_nm[n]


class ReferenceRecorder:
    """Collects a :class:`Reference` from a run (``record_episode``'s ``observe`` hook)."""

    def __init__(self, observation: Observation, truth: WorldTruth) -> None:
        self.palm = [np.array(truth.left_palm_pos_m, dtype=float)]
        self.angles = [np.array(observation.joint_angles_rad, dtype=float)]
        self.torques = [np.array(observation.joint_torques_nm, dtype=float)]

    def __call__(self, observation: Observation, truth: WorldTruth) -> None:
        self.palm.append(np.array(truth.left_palm_pos_m, dtype=float))
        self.angles.append(np.array(observation.joint_angles_rad, dtype=float))
        self.torques.append(np.array(observation.joint_torques_nm, dtype=float))

    def reference(self) -> Reference:
        return Reference(np.stack(self.palm), np.stack(self.angles), np.stack(self.torques))


class CorridorOperator(CommandSource):
    """The stand-in operator: the demonstrator's next step from the reference state nearest the robot's."""

    name = OPERATOR_SOURCE
    live = LiveSourceInfo(operator_driven=True, description="the scripted demonstrator standing in for the operator")

    def __init__(self, reference: Reference) -> None:
        self.reference = reference
        self.mode = ImpedanceMode.HARD

    def set_operator_mode(self, mode: ImpedanceMode) -> None:
        self.mode = mode

    def command(self, observation: Observation) -> Command:
        targets = self.reference.next_targets_rad(observation.step, observation.joint_angles_rad)
        return Command.from_array(targets, self.mode, self.name)


@dataclass
class TakeoverRule:
    """When the stand-in operator takes over and hands back, from the palm's distance to the corridor."""

    corridor_m: float = CORRIDOR_M
    back_within_m: float = BACK_WITHIN_M
    back_after_steps: int = BACK_AFTER_STEPS
    _inside: int = 0

    def decide(self, operator_driving: bool, distance_m: float) -> Literal["take_over", "hand_back"] | None:
        """What to do after a step that ended ``distance_m`` from the reference path."""
        if not operator_driving:
            if distance_m > self.corridor_m:
                self._inside = 0
                return "take_over"
            return None
        self._inside = self._inside + 1 if distance_m <= self.back_within_m else 0
        return "hand_back" if self._inside >= self.back_after_steps else None


@dataclass
class Supervisor:
    """After each step of ``run`` (``record_episode``'s ``observe`` hook): the run notes the step,
    as the live control thread has it do, then :class:`TakeoverRule` decides."""

    run: AutonomousRun
    world: World
    reference: Reference
    rule: TakeoverRule = field(default_factory=TakeoverRule)
    distances_m: list[float] = field(default_factory=list)

    def __call__(self, observation: Observation, truth: WorldTruth) -> None:
        self.run.after_step(observation, truth)
        distance = self.reference.distance_m(observation.step, truth.left_palm_pos_m)
        self.distances_m.append(distance)
        if self.run.step_count >= self.run.steps:
            return
        action = self.rule.decide(self.run.driver == "operator", distance)
        if action == "take_over":
            self.run.take_over(observation, self.world.joint_targets_rad, ImpedanceMode.HARD,
                               CorridorOperator(self.reference), OPERATOR_SOURCE)
        elif action == "hand_back":
            self.run.hand_back()


class TakeoverSettings(DriveSettings, SceneDraw):
    """What :func:`collect_takeover_rollouts` does: scenes (as ``studio dagger`` draws them), the
    rule's thresholds, and how the policy's predictions become commands."""

    bed_heights_cm: tuple[float, ...] = Field(default=KNOWN_BED_HEIGHTS_CM, min_length=1)
    rollouts_per_height: int = Field(default=10, ge=1)
    corridor_m: float = Field(default=CORRIDOR_M, gt=0.0)
    back_within_m: float = Field(default=BACK_WITHIN_M, gt=0.0)
    back_after_steps: int = Field(default=BACK_AFTER_STEPS, ge=1)

    def rule(self) -> TakeoverRule:
        return TakeoverRule(self.corridor_m, self.back_within_m, self.back_after_steps)


class TakeoverRollout(BaseModel):
    """One scene: the rollout, its reference, who drove how long, and how it did."""

    rollout_id: str
    reference_id: str
    bed_height_cm: float
    seed: int
    takeovers: list[tuple[int, int]]  # (first step the operator drove, the step it handed back at / the end)
    operator_steps: int
    steps: int
    max_distance_m: float
    rollout_reaching: bool
    rollout_lifting: bool


def record_takeover_rollout(world: World, library, policy: CommandSource, model_hash: str | None, height: float,
                            seed: int, placement: MannequinPlacement, rule: TakeoverRule,
                            steps: int = EPISODE_STEPS, checkpoint: str = "") -> TakeoverRollout:
    """One scene: the demonstrator's reference run, then the policy's with takeovers (both recorded)."""
    observation = world.reset(bed_height_cm=height, placement=placement)
    recorder = ReferenceRecorder(observation, world.truth())
    reference_episode = record_episode(library, world, ScriptedDemonstrator(world, seed=seed), observation,
                                       bed_height_cm=height, seed=seed, placement=placement, steps=steps,
                                       tags=(RELABEL_ONLY_TAG,), observe=recorder)
    reference = recorder.reference()
    observation = world.reset(bed_height_cm=height, placement=placement)
    run = AutonomousRun(policy=policy, steps=steps, checkpoint=checkpoint, model_hash=model_hash, step_budget_s=None)
    supervisor = Supervisor(run, world, reference, rule)
    try:
        rollout = record_episode(library, world, run, observation, bed_height_cm=height, seed=seed,
                                 placement=placement, steps=steps, model_hash=model_hash, tags=(ROLLOUT_TAG,),
                                 observe=supervisor)
    finally:
        run.close()
    stretches = [(t.start_step, t.end_step if t.end_step is not None else run.step_count) for t in run.takeovers]
    if stretches:  # as the live studio labels a run with a takeover: who drove when, then the checker's reasons
        checker = library.get(rollout.id).labels.notes
        library.label(rollout.id, tags=(ROLLOUT_TAG, TAKEOVER_TAG),
                      notes=f"operator ({OPERATOR_SOURCE}, corridor {rule.corridor_m * 100:g} cm) drove steps "
                            + ", ".join(f"{a}-{b}" for a, b in stretches) + (f"; checker: {checker}" if checker else ""))
    return TakeoverRollout(rollout_id=rollout.id, reference_id=reference_episode.id, bed_height_cm=height, seed=seed,
                           takeovers=stretches, operator_steps=sum(b - a for a, b in stretches), steps=rollout.steps,
                           max_distance_m=max(supervisor.distances_m, default=0.0),
                           rollout_reaching=rollout.reaching_success, rollout_lifting=rollout.lifting_success)


def collect_takeover_rollouts(checkpoint: str | os.PathLike, library,
                              settings: TakeoverSettings = TakeoverSettings(), steps: int = EPISODE_STEPS,
                              on_rollout: Callable[[TakeoverRollout], None] | None = None) -> list[TakeoverRollout]:
    """A reference and a takeover rollout per scene into ``library`` (the scenes ``studio dagger``
    draws with the same settings and seed).

    Raises:
        CheckpointError: The checkpoint cannot be loaded (nothing is recorded).
    """
    from policy.infer import PolicySource

    checkpoint = Path(checkpoint)
    model_hash = checkpoint_hash(checkpoint)
    policy = PolicySource.from_checkpoint(checkpoint, **settings.drive_options())
    world = World(WorldConfig(bed_height_cm=settings.bed_heights_cm[0]))
    done: list[TakeoverRollout] = []
    try:
        for height in settings.bed_heights_cm:
            for seed in settings.draw_seeds(float(height), settings.rollouts_per_height):
                placement = MannequinPlacement.sample(seed, xy_m=settings.placement_xy_m)
                done.append(record_takeover_rollout(world, library, policy, model_hash, float(height), seed,
                                                    placement, settings.rule(), steps, str(checkpoint)))
                if on_rollout is not None:
                    on_rollout(done[-1])
    finally:
        world.close()
    return done
