"""Reading episode files back: aligned numpy arrays per step.

:func:`read_episode` is what the training dataset, the review UI and the exporter use. It
reads complete files and, record by record, truncated ones too (a crash or a full disk):
whatever was flushed is returned, and only steps with every channel present are kept.
:func:`read_step_images` reads the two eye images of one step of a complete file through its
chunk and message indexes, without reading the rest.
"""

from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.summary import Summary
from mcap.stream_reader import CRCValidationError, StreamReader

from studio.recording import channels as ch
from studio.recording.exceptions import EpisodeFileCorrupt, NotAnEpisodeFile, StepOutOfRange
from studio.recording.metadata import (
    END_RECORD,
    EPISODE_RECORD,
    RECOVERY_RECORD,
    EpisodeEnd,
    EpisodeMetadata,
    RecoveryInfo,
    datetime_to_ns,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_SIZE_LIMIT = 256 * 1024 * 1024
# what a record cut off mid-way raises inside the mcap stream reader
_TRUNCATION_ERRORS = (McapError, struct.error, zstandard.ZstdError, CRCValidationError, ValueError,
                      UnicodeDecodeError, EOFError, MemoryError)

EpisodeStatus = Literal["complete", "recovered", "truncated"]


@dataclass
class FileRecords:
    """Every record that could be read from a file, in file order.

    Attributes:
        schemas, channels: By id.
        messages: In file order.
        metadata: Metadata records in file order.
        complete: True when the footer was reached (the file was finished properly).
        error: Why reading stopped early, if it did.
    """

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    complete: bool = False
    error: str | None = None


def check_magic(path: str | os.PathLike) -> None:
    """Raise :class:`NotAnEpisodeFile` unless the file starts with the MCAP magic."""
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise NotAnEpisodeFile(f"{Path(path).name} is not an MCAP file (bad magic)")


def read_records(path: str | os.PathLike, skip_topics: frozenset[str] = frozenset()) -> FileRecords:
    """Read a file's records: a finished file through its summary's chunk index (fast), any other
    record by record, stopping quietly where it is cut off. Messages on ``skip_topics`` may be left
    out (a finished file's are)."""
    check_magic(path)
    indexed = _indexed_records(path, skip_topics)
    if indexed is not None:
        return indexed
    out = FileRecords()
    with open(path, "rb") as f:
        reader = StreamReader(f, record_size_limit=_RECORD_SIZE_LIMIT)
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    out.messages.append(record)
                elif isinstance(record, Schema):
                    out.schemas[record.id] = record
                elif isinstance(record, Channel):
                    out.channels[record.id] = record
                elif isinstance(record, Metadata):
                    out.metadata.append(record)
                elif isinstance(record, Footer):
                    out.complete = True
        except _TRUNCATION_ERRORS as exc:
            out.complete = False
            out.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return out


_CHUNK_HEAD = struct.Struct("<QQQII")  # message start/end time, uncompressed size, crc, compression length
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, record length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _indexed_records(path: str | os.PathLike, skip_topics: frozenset[str] = frozenset()) -> FileRecords | None:
    """Every record of a finished file, read through its summary: schemas, channels and metadata
    from the summary section, messages by decompressing each indexed chunk and walking its
    records directly (the mcap package's record-by-record reader costs ~0.05 ms a message,
    most of opening an episode for review). None when the file has no usable summary or
    anything in it does not parse: the caller reads it record by record instead."""
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or not summary.chunk_indexes:
                return None
            out = FileRecords(schemas=dict(summary.schemas), channels=dict(summary.channels),
                              metadata=list(_iter_metadata(reader)), complete=True)
            skip = frozenset(cid for cid, c in summary.channels.items() if c.topic in skip_topics)
            decompressor = zstandard.ZstdDecompressor()
            for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                f.seek(index.chunk_start_offset)
                record = f.read(index.chunk_length)
                opcode, _ = _RECORD_HEAD.unpack_from(record, 0)
                if opcode != Opcode.CHUNK:
                    return None
                _, _, size, _, name_length = _CHUNK_HEAD.unpack_from(record, 9)
                at = 9 + _CHUNK_HEAD.size
                compression = record[at:at + name_length].decode()
                at += name_length
                (data_length,) = struct.unpack_from("<Q", record, at)
                data = record[at + 8:at + 8 + data_length]
                if compression == "zstd":
                    data = decompressor.decompress(data, max_output_size=size)
                elif compression != "":
                    return None
                out.messages.extend(_chunk_messages(data, skip))
            return out
    except _TRUNCATION_ERRORS + (OSError, struct.error, IndexError):
        return None


def _iter_metadata(reader) -> list[Metadata]:
    return list(reader.iter_metadata())


def _chunk_messages(data: bytes, skip: frozenset[int] = frozenset()) -> list[Message]:
    """The Message records in a decompressed chunk but those on channels ``skip`` (other records are skipped)."""
    out = []
    at, end = 0, len(data)
    message = Opcode.MESSAGE
    head, body = _RECORD_HEAD, _MESSAGE_HEAD
    while at < end:
        opcode, length = head.unpack_from(data, at)
        start = at + 9
        if opcode == message:
            channel_id, sequence, log_time, publish_time = body.unpack_from(data, start)
            if channel_id not in skip:
                out.append(Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                                   publish_time=publish_time, data=data[start + body.size:start + length]))
        at = start + length
    if at != end:
        raise struct.error("a chunk's records overrun it")
    return out


def _metadata_of(records: list[Metadata]) -> tuple[EpisodeMetadata, EpisodeEnd | None, RecoveryInfo | None]:
    episode = end = recovery = None
    for record in records:
        if record.name == EPISODE_RECORD and episode is None:
            episode = EpisodeMetadata.from_mcap(record.metadata)
        elif record.name == END_RECORD:
            end = EpisodeEnd.from_mcap(record.metadata)
        elif record.name == RECOVERY_RECORD:
            recovery = RecoveryInfo.from_mcap(record.metadata)
    if episode is None:
        raise NotAnEpisodeFile("an MCAP file the studio did not record (no studio.episode metadata)")
    return episode, end, recovery


@dataclass
class EpisodeData:
    """One episode as aligned arrays, one row per recorded control step (``T`` rows).

    Joint arrays are ordered as ``metadata.joint_names`` (left j1..j7, right j1..j7).

    Attributes:
        path: The file read.
        metadata: Bed height, source, seed, operator, software version, model hash, created.
        status: ``complete``, ``recovered`` (rebuilt after a crash) or ``truncated`` (not yet recovered).
        step: [T] control step index (1 = after the first 50 ms step).
        time_s: [T] episode time.
        images_left, images_right: [T, 64, 64, 3] uint8 eye images; None when read with
            ``images=False``.
        joint_angles_rad, joint_velocities_rad_s, joint_torques_nm: [T, 14] measured joint state.
        commanded_angles_rad: [T, 14] the targets the impedance controller tracked.
        impedance_mode: [T] ``"soft"`` / ``"hard"``.
        command_targets_rad: [T, 14] what the source asked for (before rate limiting).
        teleop_input: [T] the operator's raw input per step (a dict or None).
        drivers: [T] who drove each step: the command's source (``gizmo``, ``scripted``, a policy's
            kind ``sknet`` / ``baseline``, ...; a policy run's operator steps name the operator's source).
        policy_telemetry: [T] a policy run's record of each step (attention points, a / b, driver), or
            None for an episode no policy drove.
        events: [T] lists of events (mode switch, phase, contact begin/end) per step.
        contacts: [T] lists of ``{"robot_part", "other_part", "force_n"}`` per step.
        end: How recording stopped (None if it did not stop normally).
        recovery: Set on a recovered file.
        mannequin_bodies: Names of the mannequin's bodies (``B``), in the order of the two arrays
            below; None for files recorded before the ``/mannequin/transforms`` channel.
        mannequin_positions_m: [T, B, 3] body origins in the world frame, or None.
        mannequin_wxyz: [T, B, 4] body orientations (w, x, y, z), or None.
    """

    path: Path
    metadata: EpisodeMetadata
    status: EpisodeStatus
    step: np.ndarray
    time_s: np.ndarray
    images_left: np.ndarray | None
    images_right: np.ndarray | None
    joint_angles_rad: np.ndarray
    joint_velocities_rad_s: np.ndarray
    joint_torques_nm: np.ndarray
    commanded_angles_rad: np.ndarray
    impedance_mode: np.ndarray
    command_targets_rad: np.ndarray
    teleop_input: list[dict[str, Any] | None]
    drivers: list[str]
    policy_telemetry: list[dict[str, Any] | None] | None
    events: list[list[dict[str, Any]]]
    contacts: list[list[dict[str, Any]]]
    end: EpisodeEnd | None = None
    recovery: RecoveryInfo | None = None
    mannequin_bodies: tuple[str, ...] | None = None
    mannequin_positions_m: np.ndarray | None = None
    mannequin_wxyz: np.ndarray | None = None

    @property
    def steps(self) -> int:
        return int(self.step.shape[0])


_IMAGE_TOPICS = frozenset({ch.LEFT_IMAGE, ch.RIGHT_IMAGE})
# a step's messages are written images first, so a step with these has its images too
_STEP_TOPICS_NO_IMAGES = tuple(t for t in ch.STEP_TOPICS if t not in _IMAGE_TOPICS)


def _complete_steps(records: FileRecords, required: tuple[str, ...] = ch.STEP_TOPICS
                    ) -> tuple[list[int], dict[str, dict[int, bytes]]]:
    topic_of = {cid: c.topic for cid, c in records.channels.items()}
    by_topic: dict[str, dict[int, bytes]] = {}
    for message in records.messages:
        topic = topic_of.get(message.channel_id)
        if topic is not None:
            by_topic.setdefault(topic, {})[message.sequence] = message.data
    present = [by_topic.get(topic, {}) for topic in required]
    steps = sorted(set.intersection(*(set(d) for d in present))) if present else []
    return steps, by_topic


def count_complete_steps(records: FileRecords) -> int:
    return len(_complete_steps(records)[0])


def read_episode(path: str | os.PathLike, images: bool = True) -> EpisodeData:
    """Read an episode file (complete, recovered or truncated) into aligned arrays.

    Args:
        path: The file.
        images: Decode the eye images; with False, ``images_left`` and ``images_right`` are None
            and every other field is as with True (what review needs, much faster).

    Raises:
        FileNotFoundError: No such file.
        NotAnEpisodeFile: Not MCAP, or not recorded by the studio.
        EpisodeFileCorrupt: Its messages cannot be decoded.
    """
    path = Path(path)
    records = read_records(path, skip_topics=frozenset() if images else _IMAGE_TOPICS)
    metadata, end, recovery = _metadata_of(records.metadata)
    status: EpisodeStatus = "recovered" if recovery is not None else ("complete" if records.complete else "truncated")
    steps, by_topic = _complete_steps(records, required=ch.STEP_TOPICS if images else _STEP_TOPICS_NO_IMAGES)
    n = len(steps)
    size = metadata.image_size_px
    n_joints = len(metadata.joint_names)
    images_left = np.empty((n, size, size, 3), np.uint8) if images else None
    images_right = np.empty((n, size, size, 3), np.uint8) if images else None
    angles, velocities, torques, commanded, targets = (np.empty((n, n_joints)) for _ in range(5))
    modes: list[str] = []
    time_s = np.empty(n)
    inputs: list[dict[str, Any] | None] = []
    drivers: list[str] = []
    telemetry: list[dict[str, Any] | None] = []
    events: list[list[dict[str, Any]]] = []
    contacts: list[list[dict[str, Any]]] = []
    try:
        for i, s in enumerate(steps):
            if images_left is not None and images_right is not None:
                images_left[i] = ch.decode_image(by_topic[ch.LEFT_IMAGE][s])
                images_right[i] = ch.decode_image(by_topic[ch.RIGHT_IMAGE][s])
            angles[i], velocities[i], torques[i] = ch.decode_joint_states(by_topic[ch.JOINT_STATES][s])
            commanded[i] = ch.decode_joint_positions(by_topic[ch.JOINT_COMMANDS][s])
            modes.append(json.loads(by_topic[ch.IMPEDANCE_MODE][s])["mode"])
            teleop = json.loads(by_topic[ch.TELEOP_INPUT][s]) if s in by_topic.get(ch.TELEOP_INPUT, {}) else None
            targets[i] = teleop["joint_targets_rad"] if teleop else np.nan
            inputs.append(teleop["input"] if teleop else None)
            drivers.append(teleop.get("source", "") if teleop else "")
            telemetry_of = by_topic.get(ch.POLICY_TELEMETRY, {})
            telemetry.append(json.loads(telemetry_of[s]) if s in telemetry_of else None)
            step_events = json.loads(by_topic[ch.EVENTS][s]) if s in by_topic.get(ch.EVENTS, {}) else {}
            events.append(step_events.get("events", []))
            contacts.append(step_events.get("contacts", []))
        bodies, body_positions, body_wxyz = _mannequin_poses(steps, by_topic.get(ch.MANNEQUIN_TRANSFORMS, {}))
    except (ValueError, KeyError, TypeError) as exc:  # protobuf DecodeError is a ValueError too
        raise EpisodeFileCorrupt(f"{path.name}: step {s} cannot be decoded ({exc})") from exc
    first_ns = datetime_to_ns(metadata.created)
    stamp_of = {m.sequence: m.log_time for m in records.messages
                if records.channels.get(m.channel_id) is not None
                and records.channels[m.channel_id].topic == ch.JOINT_STATES}
    for i, s in enumerate(steps):
        time_s[i] = (stamp_of[s] - first_ns) / 1e9
    return EpisodeData(
        path=path, metadata=metadata, status=status,
        step=np.asarray(steps, dtype=np.int64), time_s=time_s,
        images_left=images_left, images_right=images_right,
        joint_angles_rad=angles, joint_velocities_rad_s=velocities, joint_torques_nm=torques,
        commanded_angles_rad=commanded, impedance_mode=np.asarray(modes, dtype="<U4"),
        command_targets_rad=targets, teleop_input=inputs, drivers=drivers,
        policy_telemetry=telemetry if any(t is not None for t in telemetry) else None, events=events, contacts=contacts,
        end=end, recovery=recovery,
        mannequin_bodies=bodies, mannequin_positions_m=body_positions, mannequin_wxyz=body_wxyz,
    )


def _mannequin_poses(steps: list[int], messages: dict[int, bytes]
                     ) -> tuple[tuple[str, ...] | None, np.ndarray | None, np.ndarray | None]:
    """The body poses of ``steps``: all three None unless every step has them, for the same bodies
    (a file from before the channel has none; the writer puts them first in a step, so a step
    with every other channel has them too)."""
    if not steps or any(s not in messages for s in steps):
        return None, None, None
    bodies: tuple[str, ...] | None = None
    positions, wxyz = [], []
    for s in steps:
        names, p, q = ch.decode_transforms(messages[s])
        if bodies is None:
            bodies = names
        elif names != bodies:
            raise ValueError(f"mannequin bodies change from {bodies} to {names}")
        positions.append(p)
        wxyz.append(q)
    n = len(bodies or ())
    return bodies, np.asarray(positions, dtype=np.float64).reshape(-1, n, 3), \
        np.asarray(wxyz, dtype=np.float64).reshape(-1, n, 4)


def read_step_images(path: str | os.PathLike, row: int) -> tuple[np.ndarray, np.ndarray]:
    """The left and right eye images of one step: row ``row`` of :func:`read_episode`'s arrays
    (``data.step[row]`` is its control step number).

    A complete file is read through its summary: the message indexes of the left-image channel
    say which chunk holds the row, and only that chunk is decompressed (a few ms for any
    length). A truncated file, or one without indexes, is read whole (only the two images
    are decoded).

    Raises:
        StepOutOfRange: ``row`` is not in ``[0, T)``.
        NotAnEpisodeFile: Not an MCAP file.
        EpisodeFileCorrupt: The images cannot be decoded.
    """
    path = Path(path)
    check_magic(path)
    row = int(row)
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
            found = _indexed_step_images(f, reader, summary, row) if summary is not None else None
        except _TRUNCATION_ERRORS:
            found = None  # no footer or summary (truncated): read it whole below
    if found is None:
        found = _scanned_step_images(path, row)
    try:
        return ch.decode_image(found[0]), ch.decode_image(found[1])
    except ValueError as exc:  # protobuf DecodeError is a ValueError too
        raise EpisodeFileCorrupt(f"{path.name}: the images of step row {row} cannot be decoded ({exc})") from exc


def _message_index_entries(f, offset: int, channel_id: int, skip: int) -> int | list[int] | None:
    """The MessageIndex record at ``offset``: its entry count if it has no more than ``skip``
    entries (only its header is read), else the log times of its entries; None if the record
    is not the expected one."""
    f.seek(offset)
    head = f.read(15)  # opcode u8, record length u64, channel id u16, entries length u32
    if len(head) < 15 or head[0] != Opcode.MESSAGE_INDEX:
        return None
    channel, entries_length = struct.unpack_from("<HI", head, 9)
    if channel != channel_id or entries_length % 16:
        return None
    count = entries_length // 16
    if count <= skip:
        return count
    body = f.read(entries_length)
    if len(body) < entries_length:
        return None
    return list(struct.unpack(f"<{2 * count}Q", body)[0::2])


def _scanned_step_images(path: Path, row: int) -> tuple[bytes, bytes]:
    """The row's two image messages from a full read of the file's records."""
    records = read_records(path)
    steps, by_topic = _complete_steps(records)
    if not 0 <= row < len(steps):
        raise _out_of_range(row, len(steps))
    return by_topic[ch.LEFT_IMAGE][steps[row]], by_topic[ch.RIGHT_IMAGE][steps[row]]


def _out_of_range(row: int, steps: int) -> StepOutOfRange:
    return StepOutOfRange(f"step row {row} is not in the episode (it has {steps} steps: rows 0-{steps - 1})"
                          if steps else f"step row {row} is not in the episode (it has no steps)")


def _indexed_step_images(f, reader, summary: Summary, row: int) -> tuple[bytes, bytes] | None:
    """The row's two image messages found through the indexes, or None where the indexes cannot say."""
    ids = {c.topic: c.id for c in summary.channels.values()}
    if summary.statistics is None or any(topic not in ids for topic in ch.STEP_TOPICS):
        return None
    counts = summary.statistics.channel_message_counts
    # a trailing step cut off mid-way (a recovered file) lacks a later topic: the least count is T
    steps = min(counts.get(ids[topic], 0) for topic in ch.STEP_TOPICS)
    if not 0 <= row < steps:
        raise _out_of_range(row, steps)
    left = ids[ch.LEFT_IMAGE]
    # chunks are in file order, and the recorder writes steps in order: count left images up to the row
    seen = 0
    log_time = None
    for chunk in summary.chunk_indexes:
        if not chunk.message_index_offsets:
            return None  # a chunk without message indexes: what it holds is unknown
        offset = chunk.message_index_offsets.get(left)
        if offset is None:
            continue  # no left image in this chunk
        entries = _message_index_entries(f, offset, left, skip=row - seen)
        if entries is None:
            return None
        if isinstance(entries, int):
            seen += entries
            continue
        log_time = entries[row - seen]
        break
    if log_time is None:
        return None
    found = {}
    for _, channel, message in reader.iter_messages(topics=[ch.LEFT_IMAGE, ch.RIGHT_IMAGE],
                                                    starting_at=log_time, ending_at=log_time):
        if channel.topic in found:
            return None  # two steps share a time stamp: let the full read tell them apart
        found[channel.topic] = message
    left_msg, right_msg = found.get(ch.LEFT_IMAGE), found.get(ch.RIGHT_IMAGE)
    if left_msg is None or right_msg is None or left_msg.sequence != right_msg.sequence:
        return None
    return left_msg.data, right_msg.data


@dataclass(frozen=True)
class EpisodeFileInfo:
    """What the index needs from a file, read without decoding images where possible.

    Attributes:
        metadata, end, recovery: The file's metadata records.
        status: ``complete``, ``recovered`` or ``truncated``.
        steps: Complete steps in the file.
        duration_s: Episode time spanned by them.
        size_bytes: File size.
    """

    metadata: EpisodeMetadata
    end: EpisodeEnd | None
    recovery: RecoveryInfo | None
    status: EpisodeStatus
    steps: int
    duration_s: float
    size_bytes: int


def is_complete(path: str | os.PathLike) -> bool:
    """True when the file ends with a readable footer and summary (it was finished)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 2 * len(MCAP_MAGIC):
                return False
            f.seek(-len(MCAP_MAGIC), os.SEEK_END)
            if f.read() != MCAP_MAGIC:
                return False
            f.seek(0)
            return make_reader(f).get_summary() is not None
    except _TRUNCATION_ERRORS:
        return False


def inspect_episode(path: str | os.PathLike) -> EpisodeFileInfo:
    """Metadata, status and step count of an episode file.

    Raises:
        NotAnEpisodeFile: Not MCAP, or not recorded by the studio.
    """
    path = Path(path)
    check_magic(path)
    size = path.stat().st_size
    if is_complete(path):
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            metadata, end, recovery = _metadata_of(list(reader.iter_metadata()))
        if recovery is not None:
            steps = recovery.steps
        elif end is not None:
            steps = end.steps
        else:
            joint_channel = next((c.id for c in summary.channels.values() if c.topic == ch.JOINT_STATES), None)
            steps = summary.statistics.channel_message_counts.get(joint_channel, 0) if summary.statistics else 0
        if end is not None:
            duration = end.duration_s
        elif summary.statistics and steps:
            duration = (summary.statistics.message_end_time - summary.statistics.message_start_time) / 1e9
        else:
            duration = 0.0
        return EpisodeFileInfo(metadata, end, recovery, "recovered" if recovery else "complete", steps, duration, size)
    records = read_records(path)
    metadata, end, recovery = _metadata_of(records.metadata)
    steps, by_topic = _complete_steps(records)
    return EpisodeFileInfo(metadata, end, recovery, "truncated", len(steps),
                           metadata.control_period_s * (len(steps) - 1) if steps else 0.0, size)
