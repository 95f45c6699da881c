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
from studio.recording import CHUNK_PERIOD_S, StepOutOfRange, is_complete, read_episode, read_step_images
from studio.recording import reader as reader_module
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
    assert data.mannequin_bodies == records[0].mannequin.bodies
    assert len(data.mannequin_bodies) == 8 and "mannequin_neck" in data.mannequin_bodies
    assert np.array_equal(data.mannequin_positions_m, np.stack([r.mannequin.positions_m for r in records]))
    assert np.array_equal(data.mannequin_wxyz, np.stack([r.mannequin.wxyz for r in records]))


def test_reading_without_images_gives_every_other_array_unchanged(recorded):
    _, path, _ = recorded
    full, light = read_episode(path), read_episode(path, images=False)
    assert light.images_left is None and light.images_right is None
    for name in ("step", "time_s", "joint_angles_rad", "joint_velocities_rad_s", "joint_torques_nm",
                 "commanded_angles_rad", "impedance_mode", "command_targets_rad", "mannequin_positions_m",
                 "mannequin_wxyz"):
        assert np.array_equal(getattr(light, name), getattr(full, name)), name
    assert (light.teleop_input, light.events, light.contacts, light.mannequin_bodies) == \
        (full.teleop_input, full.events, full.contacts, full.mannequin_bodies)
    assert (light.metadata, light.status, light.end) == (full.metadata, full.status, full.end)


def test_a_finished_file_read_through_its_chunk_index_gives_the_record_by_record_messages(recorded, monkeypatch):
    _, path, _ = recorded
    indexed = reader_module.read_records(path)
    monkeypatch.setattr(reader_module, "_indexed_records", lambda *args: None)
    streamed = reader_module.read_records(path)
    assert indexed.complete and streamed.complete
    fields = lambda records: [(m.channel_id, m.sequence, m.log_time, m.publish_time, m.data) for m in records.messages]
    assert fields(indexed) == fields(streamed) and len(indexed.messages) > 8 * ROUND_TRIP_STEPS - 1
    assert {i: c.topic for i, c in indexed.channels.items()} == {i: c.topic for i, c in streamed.channels.items()}
    assert [(m.name, m.metadata) for m in indexed.metadata] == [(m.name, m.metadata) for m in streamed.metadata]


def test_one_steps_images_come_through_the_index_without_reading_the_file(recorded, monkeypatch):
    _, path, _ = recorded
    full = read_episode(path)
    # the indexed path must not fall back to reading every record
    monkeypatch.setattr(reader_module, "read_records", _no_full_read)
    for row in (0, 1, 9, 10, 11, 77, ROUND_TRIP_STEPS - 1):
        left, right = read_step_images(path, row)
        assert np.array_equal(left, full.images_left[row]) and np.array_equal(right, full.images_right[row]), row
    for row in (-1, ROUND_TRIP_STEPS):
        with pytest.raises(StepOutOfRange, match=f"step row {row} is not in the episode"):
            read_step_images(path, row)


def _no_full_read(path):
    raise AssertionError("read the whole file")


def test_one_steps_images_of_a_truncated_file_come_from_a_full_read(recorded, tmp_path):
    _, path, _ = recorded
    cut = tmp_path / path.name
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    partial = read_episode(cut)
    assert partial.status == "truncated" and 0 < partial.steps < ROUND_TRIP_STEPS
    for row in (0, partial.steps - 1):
        left, right = read_step_images(cut, row)
        assert np.array_equal(left, partial.images_left[row]) and np.array_equal(right, partial.images_right[row])
    with pytest.raises(StepOutOfRange):
        read_step_images(cut, partial.steps)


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
            "/mannequin/transforms": ("foxglove.FrameTransforms", "protobuf", "protobuf"),
            "/policy/telemetry": ("studio.PolicyTelemetry", "jsonschema", "json"),
        }
        counts = summary.statistics.channel_message_counts
        # every channel has one message a step, but a policy's telemetry: no policy drove this episode
        assert all(counts.get(c.id, 0) == (0 if c.topic == "/policy/telemetry" else ROUND_TRIP_STEPS)
                   for c in summary.channels.values())
        first = {}
        for _, channel, message, decoded in reader.iter_decoded_messages(
                topics=["/camera/left/image", "/joint_states", "/mannequin/transforms"]):
            first.setdefault(channel.topic, (message, decoded))
    _, image = first["/camera/left/image"]
    assert (image.width, image.height, image.encoding, image.step) == (64, 64, "rgb8", 192)
    assert bytes(image.data) == records[0].observation.left_image.tobytes()
    message, joints = first["/joint_states"]
    assert [j.name for j in joints.joints][:2] == ["left_j1", "left_j2"]
    assert [j.effort for j in joints.joints] == records[0].observation.joint_torques_nm.tolist()
    assert message.sequence == records[0].observation.step
    assert message.log_time == joints.timestamp.seconds * 10**9 + joints.timestamp.nanos
    message, transforms = first["/mannequin/transforms"]
    poses = records[0].mannequin
    assert message.sequence == records[0].observation.step
    frames = [(t.parent_frame_id, t.child_frame_id) for t in transforms.transforms]
    assert frames == [("world", body) for body in poses.bodies]
    assert [[t.translation.x, t.translation.y, t.translation.z] for t in transforms.transforms] == \
        poses.positions_m.tolist()
    assert [[t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z] for t in transforms.transforms] == \
        poses.wxyz.tolist()
    assert all(t.timestamp.seconds * 10**9 + t.timestamp.nanos == message.log_time for t in transforms.transforms)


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
