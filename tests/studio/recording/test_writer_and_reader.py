"""The episode recorder and reader: what the world produced is what comes back, the file
opens in an independent MCAP reader with Foxglove schemas, and it is on disk while recording."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from studio import __version__
from studio.control.loop import ControlLoop, StepRecord
from studio.episodes import EpisodeLibrary
from studio.recording import CHUNK_PERIOD_S, is_complete, read_episode
from studio.sim.world import World, WorldConfig
from studio.teleop.scripted import ScriptedDemonstrator

# past the soft -> hard switch (~7.1-7.4 s) so both modes and a phase change are recorded
ROUND_TRIP_STEPS = 160


class _Tee:
    """Keeps what the loop hands the recorder, to compare with what is read back."""

    def __init__(self, recorder) -> None:
        self.recorder = recorder
        self.records: list[StepRecord] = []

    def write_step(self, record: StepRecord) -> None:
        self.records.append(record)
        self.recorder.write_step(record)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    library = EpisodeLibrary(tmp_path_factory.mktemp("recordings"))
    world = World(WorldConfig(bed_height_cm=62.0))
    observation = world.reset(bed_height_cm=62.0)
    source = ScriptedDemonstrator(world, seed=7)
    source.reset(observation)
    loop = ControlLoop(world, observation)
    recorder = library.new_recording(bed_height_cm=62.0, source=source.name, seed=7, operator="ada")
    tee = _Tee(recorder)
    loop.sink = tee
    for _ in range(ROUND_TRIP_STEPS):
        loop.step(source)
    recorder.close()
    world.close()
    yield library, recorder.path, tee.records
    library.close()


def test_round_trip_arrays_equal_what_the_world_produced(recorded):
    _, path, records = recorded
    data = read_episode(path)
    assert data.steps == len(records) == ROUND_TRIP_STEPS
    assert data.status == "complete"
    obs = [r.observation for r in records]
    np.testing.assert_array_equal(data.step, [o.step for o in obs])
    np.testing.assert_allclose(data.time_s, [o.time_s for o in obs], rtol=0, atol=1e-9)
    assert data.images_left.dtype == np.uint8 and data.images_left.shape == (ROUND_TRIP_STEPS, 64, 64, 3)
    assert np.array_equal(data.images_left, np.stack([o.left_image for o in obs]))
    assert np.array_equal(data.images_right, np.stack([o.right_image for o in obs]))
    # float64 end to end: exact
    assert np.array_equal(data.joint_angles_rad, np.stack([o.joint_angles_rad for o in obs]))
    assert np.array_equal(data.joint_velocities_rad_s, np.stack([o.joint_velocities_rad_s for o in obs]))
    assert np.array_equal(data.joint_torques_nm, np.stack([o.joint_torques_nm for o in obs]))
    assert np.array_equal(data.commanded_angles_rad, np.stack([o.commanded_angles_rad for o in obs]))
    assert np.array_equal(data.command_targets_rad, np.stack([r.command.as_array() for r in records]))
    assert list(data.impedance_mode) == [o.impedance_mode.value for o in obs]
    assert {"soft", "hard"} <= set(data.impedance_mode)
    assert data.events == [list(r.events) for r in records]
    assert data.contacts == [[{"robot_part": c.robot_part, "other_part": c.other_part, "force_n": c.force_n}
                              for c in o.contacts] for o in obs]
    assert data.teleop_input == [r.teleop_input for r in records]


def test_metadata_record_holds_bed_height_source_seed_operator_version(recorded):
    _, path, _ = recorded
    meta = read_episode(path).metadata
    assert (meta.bed_height_cm, meta.source, meta.seed, meta.operator) == (62.0, "scripted", 7, "ada")
    assert meta.software_version == __version__
    assert meta.episode_id == path.stem
    with open(path, "rb") as f:
        records = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert records["studio.episode"]["bed_height_cm"] == "62.0"
    assert records["studio.episode"]["source"] == "scripted"
    assert records["studio.episode_end"]["steps"] == str(ROUND_TRIP_STEPS)


def test_independent_reader_decodes_foxglove_schemas_from_the_file(recorded):
    """mcap's seeking reader + mcap-protobuf's decoder build message classes from the schemas
    embedded in the file (not from our code): what Foxglove does."""
    _, path, records = recorded
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding,
                             c.message_encoding) for c in summary.channels.values()}
        assert schemas == {
            "/camera/left/image": ("foxglove.RawImage", "protobuf", "protobuf"),
            "/camera/right/image": ("foxglove.RawImage", "protobuf", "protobuf"),
            "/joint_states": ("foxglove.JointStates", "protobuf", "protobuf"),
            "/joint_commands": ("foxglove.JointStates", "protobuf", "protobuf"),
            "/impedance_mode": ("studio.ImpedanceMode", "jsonschema", "json"),
            "/teleop/input": ("studio.TeleopInput", "jsonschema", "json"),
            "/events": ("studio.StepEvents", "jsonschema", "json"),
        }
        counts = summary.statistics.channel_message_counts
        assert all(counts[c.id] == ROUND_TRIP_STEPS for c in summary.channels.values())
        first = {}
        for _, channel, message, decoded in reader.iter_decoded_messages(
                topics=["/camera/left/image", "/joint_states"]):
            first.setdefault(channel.topic, (message, decoded))
    _, image = first["/camera/left/image"]
    assert (image.width, image.height, image.encoding, image.step) == (64, 64, "rgb8", 192)
    assert bytes(image.data) == records[0].observation.left_image.tobytes()
    message, joints = first["/joint_states"]
    assert [j.name for j in joints.joints][:2] == ["left_j1", "left_j2"]
    assert [j.effort for j in joints.joints] == records[0].observation.joint_torques_nm.tolist()
    assert message.sequence == records[0].observation.step
    assert message.log_time == joints.timestamp.seconds * 10**9 + joints.timestamp.nanos


def test_every_chunk_passes_its_crc_check(recorded):
    _, path, _ = recorded
    with open(path, "rb") as f:
        kinds = {type(r).__name__ for r in StreamReader(f, validate_crcs=True).records}
    assert {"Header", "Schema", "Channel", "Message", "Metadata", "DataEnd", "Footer"} <= kinds


def test_json_channels_validate_as_plain_json(recorded):
    _, path, records = recorded
    with open(path, "rb") as f:
        modes = [json.loads(m.data) for _, c, m in make_reader(f).iter_messages(topics=["/impedance_mode"])]
    assert [m["mode"] for m in modes] == [r.observation.impedance_mode.value for r in records]


def test_chunks_are_closed_at_least_every_half_second_of_episode_time(recorded):
    _, path, _ = recorded
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert all(c.compression == "zstd" for c in chunks)
    spans_s = [(c.message_end_time - c.message_start_time) / 1e9 for c in chunks]
    assert max(spans_s) < CHUNK_PERIOD_S + 1e-6
    assert len(chunks) >= ROUND_TRIP_STEPS * 0.05 / CHUNK_PERIOD_S - 1


@pytest.fixture(scope="module")
def few_records():
    world = World(WorldConfig())
    observation = world.reset()
    source = ScriptedDemonstrator(world, seed=1)
    loop = ControlLoop(world, observation)
    records = [loop.step(source) for _ in range(25)]
    world.close()
    return records


def test_steps_reach_the_disk_while_the_episode_runs(tmp_path, few_records):
    with EpisodeLibrary(tmp_path) as library:
        recorder = library.new_recording(bed_height_cm=65.0, source="scripted")
        for record in few_records:
            recorder.write_step(record)
        # not closed: no footer yet, yet every closed chunk is readable
        assert not is_complete(recorder.path)
        on_disk = read_episode(recorder.path)
        assert on_disk.status == "truncated"
        assert on_disk.steps >= len(few_records) - CHUNK_PERIOD_S / 0.05
        recorder.close()
        assert read_episode(recorder.path).steps == len(few_records)


def test_a_stalled_loop_still_gets_its_last_steps_flushed_by_wall_time(tmp_path, few_records):
    with EpisodeLibrary(tmp_path) as library:
        recorder = library.new_recording(bed_height_cm=65.0, source="scripted")
        for record in few_records[:2]:  # 0.1 s of episode time: no chunk closed by episode time
            recorder.write_step(record)
        time.sleep(CHUNK_PERIOD_S + 0.5)
        assert read_episode(recorder.path).steps == 2
        recorder.close()


def test_closed_episode_is_indexed_complete(recorded):
    library, path, _ = recorded
    (summary,) = library.list()
    assert (summary.id, summary.status, summary.steps, summary.bed_height_cm) == (path.stem, "complete",
                                                                                  ROUND_TRIP_STEPS, 62.0)
    assert summary.duration_s == pytest.approx((ROUND_TRIP_STEPS - 1) * 0.05)


def test_live_slices_record_one_step_per_fifty_ms_like_the_server(tmp_path):
    """The server drives ``loop.tick`` on 10 ms slices; every fifth slice reaches the recorder."""
    world = World(WorldConfig())
    observation = world.reset()
    source = ScriptedDemonstrator(world, seed=4)
    loop = ControlLoop(world, observation)
    with EpisodeLibrary(tmp_path) as library:
        recorder = library.new_recording(bed_height_cm=65.0, source=source.name)
        loop.sink = recorder
        records = [r for r in (loop.tick(source) for _ in range(5 * 12)) if r is not None]
        recorder.close()
        data = library.read(recorder.episode_id)
    world.close()
    assert data.steps == len(records) == 12
    assert list(data.step) == list(range(1, 13))
    np.testing.assert_allclose(data.time_s, np.arange(1, 13) * 0.05, atol=1e-9)
    assert np.array_equal(data.images_right, np.stack([r.observation.right_image for r in records]))
