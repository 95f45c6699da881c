"""Scripted demonstrations, recorded exactly as teleoperation records them.

The scripted demonstrator is one more :class:`~studio.control.source.CommandSource`; its
commands go through :class:`~studio.control.loop.ControlLoop` into the world, and the
loop's sink (the episode recorder) writes each step. No second path.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from studio.control.loop import ControlLoop
from studio.evaluation.success import Trajectory, judge
from studio.episodes.exceptions import EpisodeLibraryError
from studio.episodes.library import EpisodeLibrary
from studio.sim.types import Observation, WorldTruth
from studio.sim.world import MannequinPlacement, World, WorldConfig
from studio.control.source import CommandSource
from studio.teleop.scripted import EPISODE_STEPS, ScriptedDemonstrator

TRAINING_BED_HEIGHTS_CM = (59.0, 65.0, 71.0)


@dataclass(frozen=True)
class RecordedEpisode:
    """One recorded episode and the success checker's verdict on it."""

    id: str
    path: Path
    steps: int
    bed_height_cm: float
    seed: int
    reaching_success: bool = False
    lifting_success: bool = False


def record_scripted_episodes(library: EpisodeLibrary, episodes: int,
                             bed_heights_cm: Sequence[float] = TRAINING_BED_HEIGHTS_CM, seed: int = 0,
                             steps: int = EPISODE_STEPS, operator: str = "",
                             on_step: Callable[[int, int], None] | None = None,
                             world: World | None = None) -> list[RecordedEpisode]:
    """Record ``episodes`` scripted demonstrations, cycling through ``bed_heights_cm``.

    Episode ``i`` uses bed height ``bed_heights_cm[i % len]``, demonstrator seed ``seed + i`` and a
    seeded mannequin placement (±3 cm, ±3°) recorded in the episode metadata. Each episode is
    labelled by the success checker (success, phase boundary = lift onset step).

    Args:
        library: Where the episodes go.
        episodes: How many.
        bed_heights_cm: Heights to cycle through.
        seed: Seed of the first episode.
        steps: Control steps per episode (260 = 13 s at 20 Hz).
        operator: Written into the metadata.
        on_step: Called with (episode index, step) after every recorded step.
        world: A world to reuse (one is made otherwise).

    Raises:
        RecordingWriteError: The disk filled up (the partial episode is kept).
    """
    own_world = world is None
    world = world or World(WorldConfig(bed_height_cm=bed_heights_cm[0]))
    done: list[RecordedEpisode] = []
    try:
        for i in range(episodes):
            height, episode_seed = float(bed_heights_cm[i % len(bed_heights_cm)]), seed + i
            # the mannequin is laid down a little differently each time, as in evaluation
            placement = MannequinPlacement.sample(episode_seed + 10_000)
            observation = world.reset(bed_height_cm=height, placement=placement)
            source = ScriptedDemonstrator(world, seed=episode_seed)
            step_hook = (lambda step, i=i: on_step(i, step)) if on_step is not None else None
            done.append(record_episode(library, world, source, observation, bed_height_cm=height, seed=episode_seed,
                                       placement=placement, steps=steps, operator=operator, on_step=step_hook))
    finally:
        if own_world:
            world.close()
    return done


def record_episode(library: EpisodeLibrary, world: World, source: CommandSource, observation: Observation, *,
                   bed_height_cm: float, seed: int, placement: MannequinPlacement, steps: int = EPISODE_STEPS,
                   operator: str = "", model_hash: str | None = None, tags: tuple[str, ...] = (),
                   on_step: Callable[[int], None] | None = None,
                   observe: Callable[[Observation, WorldTruth], None] | None = None) -> RecordedEpisode:
    """Let ``source`` drive ``world`` from ``observation`` (its reset) through the control loop
    into a new recording, then label it with the success checker's verdict and ``tags``.

    ``observe(observation, truth)``, if given, runs after every step with what the step ended in
    (before the source's next command: a supervisor can take over there, as the live server's
    control thread does after each step).

    Raises:
        RecordingWriteError: The disk filled up (the partial episode is kept).
    """
    source.reset(observation)
    loop = ControlLoop(world, observation)
    recorder = library.new_recording(bed_height_cm=bed_height_cm, source=source.name, seed=seed, operator=operator,
                                     image_size_px=world.config.image_size, placement=placement,
                                     model_hash=model_hash)
    loop.sink = recorder
    trajectory = Trajectory()
    try:
        with recorder:
            while loop.observation.step < steps and not source.done(loop.observation):
                loop.step(source)
                truth = world.truth()
                trajectory.append(loop.observation, truth)
                if observe is not None:
                    observe(loop.observation, truth)
                if on_step is not None:
                    on_step(loop.observation.step)
    except BaseException:
        # the partial episode stays (as after a crash) but is marked, so training leaves it out
        try:
            library.label(recorder.metadata.episode_id, success=False, tags=tags,
                          notes=f"interrupted at step {loop.observation.step} of {steps}")
        except (EpisodeLibraryError, OSError, ValueError):
            pass  # not indexed yet (a full disk): the next opening recovers it, unlabelled
        raise
    # the success checker labels what the source achieved (a reviewer can relabel)
    verdict = judge(trajectory)
    library.label(recorder.metadata.episode_id, success=verdict.reaching_success and verdict.lifting_success,
                  phase_boundary_step=verdict.lift_onset_step, notes="; ".join(verdict.reasons), tags=tags)
    return RecordedEpisode(recorder.metadata.episode_id, recorder.path, recorder.steps, bed_height_cm, seed,
                           verdict.reaching_success, verdict.lifting_success)
