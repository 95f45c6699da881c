"""Closed-loop data: policy rollouts relabelled by the scripted demonstrator (DAgger).

A policy trained on demonstrations alone learns from the demonstrator's own history: teacher
forced, the past angles already tell the bed height, so the image is hardly needed — until
the policy drives and its history is its own (docs/research/why-demonstrations-alone-fall-short.md, "The target is not
reached"). DAgger (Ross et al., 2011) trains on the states the policy visits, with the
demonstrator saying what it would have done there. Here, per scene (bed height, mannequin
placement, seed):

1. the scripted demonstrator does the scene; its episode is kept, tagged ``relabel-only``;
2. the policy drives the same scene, its command blended with the demonstrator's
   (``β·demonstrator + (1 − β)·policy``, hard mode, as the policy runs) and, if asked,
   pushed off by a slowly wandering perturbation
   (:class:`~studio.teleop.perturbed.CommandNoise`: noise injection as in DART, Laskey et
   al., 2017, so the rollouts visit the states just off the policy's own path, with the
   demonstrator's way back as their targets); that episode is tagged ``dagger`` and
   ``relabel:<the demonstrator's id>``.

Training (:func:`policy.data.load_dataset`) then takes the rollout's images and joints as
inputs and the demonstrator's joints, aligned to the nearest point of its path, as targets.
Both episodes go through the normal command path and recorder, so they are ordinary episodes
in the library: listed, reviewed, exported like any other.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from pydantic import BaseModel, Field

from policy.checkpoint import checkpoint_hash
from policy.data import RELABEL_ONLY_TAG, RELABEL_TAG_PREFIX
from policy.drive import DriveSettings
from studio.evaluation.runner import KNOWN_BED_HEIGHTS_CM
from studio.evaluation.scenes import SceneDraw
from studio.workflows.demo import record_episode
from studio.sim.types import Command, ImpedanceMode, Observation
from studio.sim.world import MannequinPlacement, World, WorldConfig
from studio.control.source import CommandSource
from studio.teleop.perturbed import NoiseSettings
from studio.teleop.scripted import EPISODE_STEPS, ScriptedDemonstrator

ROLLOUT_SOURCE = "dagger"
ROLLOUT_TAG = "dagger"


class RolloutSettings(NoiseSettings, DriveSettings, SceneDraw):
    """What :func:`collect_rollouts` does.

    Attributes:
        bed_heights_cm: Scenes' bed heights (the training heights by default).
        rollouts_per_height: Scenes per height.
        beta: Share of the demonstrator in the executed command (0: the policy alone).
        seed, placement_xy_m, min_along_body_m, along_side: How the scenes are drawn
            (:class:`~studio.evaluation.scenes.SceneDraw`, as ``studio eval`` draws its trials).
            Wider scenes give the policy more of what the mannequin's placement changes to
            learn from.
        noise_rad: Std of the perturbation added to every joint's executed target in the
            rollout (:class:`~studio.teleop.perturbed.CommandNoise`, seeded by the scene;
            0: none). The policy reads the states it leads to;
            the demonstrator's episode is recorded without it.
        noise_tau_s: The perturbation's correlation time: it wanders over about this long.
        velocity_feedforward, temporal_ensemble, torque_feedforward: How the policy's
            predictions become its commands (:class:`~policy.drive.DriveSettings`), as in
            ``studio eval``.
    """

    bed_heights_cm: tuple[float, ...] = Field(default=KNOWN_BED_HEIGHTS_CM, min_length=1)
    rollouts_per_height: int = Field(default=4, ge=1)
    beta: float = Field(default=0.5, ge=0.0, le=1.0)

    def scene_seeds(self, height: float) -> list[int]:
        """The seeds of one height's scenes: its draws k = 0, 1, .. that lie far enough along, on the side asked."""
        return self.draw_seeds(height, self.rollouts_per_height)


class RelabelledRollout(BaseModel):
    """One scene: the rollout, the demonstrator's episode that relabels it, and how each did."""

    rollout_id: str
    demonstration_id: str
    bed_height_cm: float
    seed: int
    beta: float
    noise_rad: float = 0.0
    noise_tau_s: float | None = None  # None: no noise
    drive: DriveSettings = DriveSettings()  # how the policy's predictions became its commands
    rollout_reaching: bool
    rollout_lifting: bool
    demonstration_success: bool


class BlendedSource(CommandSource):
    """``β·demonstrator + (1 − β)·policy`` joint targets, in hard mode (the policy's)."""

    name = ROLLOUT_SOURCE

    def __init__(self, demonstrator: CommandSource, policy: CommandSource, beta: float) -> None:
        self.demonstrator, self.policy, self.beta = demonstrator, policy, beta

    def reset(self, observation: Observation) -> None:
        self.demonstrator.reset(observation)
        self.policy.reset(observation)

    def command(self, observation: Observation) -> Command:
        # both are asked every step: the policy's recurrent state must follow the episode
        demonstrated = np.asarray(self.demonstrator.command(observation).joint_targets_rad)
        driven = np.asarray(self.policy.command(observation).joint_targets_rad)
        return Command.from_array(self.beta * demonstrated + (1.0 - self.beta) * driven, ImpedanceMode.HARD,
                                  self.name)


def collect_rollouts(checkpoint: str | os.PathLike, library, settings: RolloutSettings = RolloutSettings(),
                     steps: int = EPISODE_STEPS, world: World | None = None,
                     on_rollout: Callable[[RelabelledRollout], None] | None = None) -> list[RelabelledRollout]:
    """Record a demonstration and a relabelled policy rollout per scene into ``library``.

    Raises:
        CheckpointError: The checkpoint cannot be loaded (nothing is recorded).
        RecordingWriteError: The disk filled up (the partial episode is kept).
    """
    from policy.infer import PolicySource

    checkpoint = Path(checkpoint)
    model_hash = checkpoint_hash(checkpoint)
    # loaded once, so every rollout is driven by the weights the hash names; a bad checkpoint
    # fails here, before anything is recorded (reset() starts each scene afresh)
    policy = PolicySource.from_checkpoint(checkpoint, **settings.drive_options())
    own_world = world is None
    world = world or World(WorldConfig(bed_height_cm=settings.bed_heights_cm[0]))
    done: list[RelabelledRollout] = []
    try:
        for height in settings.bed_heights_cm:
            for seed in settings.scene_seeds(float(height)):
                done.append(_scene(world, library, policy, model_hash, float(height), seed, settings, steps))
                if on_rollout is not None:
                    on_rollout(done[-1])
    finally:
        if own_world:
            world.close()
    return done


def _scene(world: World, library, policy: CommandSource, model_hash: str, height: float, seed: int,
           settings: RolloutSettings, steps: int) -> RelabelledRollout:
    placement = MannequinPlacement.sample(seed, xy_m=settings.placement_xy_m)
    observation = world.reset(bed_height_cm=height, placement=placement)
    demonstration = record_episode(library, world, ScriptedDemonstrator(world, seed=seed), observation,
                                   bed_height_cm=height, seed=seed, placement=placement, steps=steps,
                                   tags=(RELABEL_ONLY_TAG,))
    observation = world.reset(bed_height_cm=height, placement=placement)
    source = settings.push(BlendedSource(ScriptedDemonstrator(world, seed=seed), policy, settings.beta), seed)
    rollout = record_episode(library, world, source, observation, bed_height_cm=height, seed=seed,
                             placement=placement, steps=steps, model_hash=model_hash, tags=(ROLLOUT_TAG,))
    # linked only once complete: an interrupted rollout stays a failed, unlinked episode
    library.label(rollout.id, tags=(ROLLOUT_TAG, RELABEL_TAG_PREFIX + demonstration.id))
    return RelabelledRollout(rollout_id=rollout.id, demonstration_id=demonstration.id, bed_height_cm=height, seed=seed,
                             beta=settings.beta, noise_rad=settings.noise_rad,
                             noise_tau_s=settings.noise_tau_s if settings.pushed else None,
                             drive=settings.drive_settings(),
                             rollout_reaching=rollout.reaching_success,
                             rollout_lifting=rollout.lifting_success,
                             demonstration_success=demonstration.reaching_success and demonstration.lifting_success)


def summarise(rollouts: Sequence[RelabelledRollout]) -> dict:
    """Counts for the CLI: rollouts, how many reached and lifted, demonstrations that succeeded."""
    return {"rollouts": len(rollouts), "rollout_reaching": sum(r.rollout_reaching for r in rollouts),
            "rollout_lifting": sum(r.rollout_lifting for r in rollouts),
            "demonstrations_successful": sum(r.demonstration_success for r in rollouts)}
