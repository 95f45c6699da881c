"""One scripted demonstration recorded through the normal path, with the live world's geom
poses kept at a few steps, and the same file stripped of its body-pose channel (an old file)."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

import studio  # noqa: F401  (MUJOCO_GL)
import mujoco

from studio.episodes import EpisodeLibrary
from studio.recording.channels import MANNEQUIN_TRANSFORMS
from studio.recording.reader import read_records
from studio.sim.world import MannequinPlacement
from studio.teleop.scripted import ScriptedDemonstrator
from studio.workflows.demo import RecordedEpisode, record_episode

BED_HEIGHT_CM = 59.0
SEED = 3
#: rows whose live geom poses are kept: start, reaching, insertion, lifting, end
CAPTURED_ROWS = (0, 40, 120, 170, 215, 259)


@dataclass(frozen=True)
class LiveRun:
    """A recorded episode and what the live world showed while it was recorded."""

    episode: RecordedEpisode
    library: EpisodeLibrary
    bed_height_cm: float
    placement: MannequinPlacement
    geoms: dict[int, tuple[np.ndarray, np.ndarray]]  # row -> live (geom_xpos, geom_xmat)

    @property
    def path(self) -> Path:
        return self.episode.path


def record_live_run(folder: Path, world, steps: int, capture: tuple[int, ...] = ()) -> LiveRun:
    """Record a demonstration as `studio demo` does (record_episode), keeping the live geom poses at ``capture`` rows.

    The live poses are those of the world's state after each step: forward kinematics on a copy
    of its ``MjData`` (its own ``geom_xpos`` lags by one physics step, and must not be touched).
    """
    library = EpisodeLibrary(folder)
    placement = MannequinPlacement.sample(SEED + 10_000)
    observation = world.reset(bed_height_cm=BED_HEIGHT_CM, placement=placement)
    geoms: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def keep(step: int) -> None:
        row = step - 1  # the first recorded step is step 1
        if row in capture:
            live = copy.copy(world.data)
            mujoco.mj_forward(world.model, live)
            geoms[row] = (live.geom_xpos.copy(), live.geom_xmat.copy())

    episode = record_episode(library, world, ScriptedDemonstrator(world, seed=SEED), observation,
                             bed_height_cm=BED_HEIGHT_CM, seed=SEED, placement=placement, steps=steps, on_step=keep)
    return LiveRun(episode, library, BED_HEIGHT_CM, placement, geoms)


def strip_body_poses(source: Path, target: Path) -> Path:
    """Copy an episode file without its ``/mannequin/transforms`` channel: a file recorded before it."""
    records = read_records(source)
    with open(target, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library="test: an episode from before the body-pose channel")
        for record in records.metadata:
            writer.add_metadata(record.name, dict(record.metadata))
        schema_ids = {0: 0}
        kept = {cid: c for cid, c in records.channels.items() if c.topic != MANNEQUIN_TRANSFORMS}
        used = {c.schema_id for c in kept.values()}
        for old_id, schema in sorted(records.schemas.items()):
            if old_id in used:
                schema_ids[old_id] = writer.register_schema(schema.name, schema.encoding, schema.data)
        channel_ids = {old_id: writer.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id],
                                                       dict(c.metadata)) for old_id, c in sorted(kept.items())}
        for message in records.messages:
            if message.channel_id in channel_ids:
                writer.add_message(channel_ids[message.channel_id], message.log_time, message.data,
                                   message.publish_time, sequence=message.sequence)
        writer.finish()
    return target


@pytest.fixture(scope="package")
def live_run(tmp_path_factory, camera_world) -> LiveRun:
    run = record_live_run(tmp_path_factory.mktemp("review"), camera_world, steps=260, capture=CAPTURED_ROWS)
    yield run
    run.library.close()


@pytest.fixture()
def record_run(camera_world):
    """Records a demonstration of so many steps into a folder: ``record_run(folder, steps)``."""
    return lambda folder, steps: record_live_run(folder, camera_world, steps)


@pytest.fixture(scope="package")
def old_file(live_run, tmp_path_factory) -> Path:
    return strip_body_poses(live_run.path, tmp_path_factory.mktemp("old") / live_run.path.name)
