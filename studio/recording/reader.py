"""Reading episode files back: aligned numpy arrays per step.

:func:`read_episode` is what the training dataset, the review UI and the exporter use. It
reads complete files and, record by record, truncated ones too (a crash or a full disk):
whatever was flushed is returned, and only steps with every channel present are kept.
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
from mcap.reader import make_reader
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from studio.recording import channels as ch
from studio.recording.exceptions import EpisodeFileCorrupt, NotAnEpisodeFile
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


def read_records(path: str | os.PathLike) -> FileRecords:
    """Read a file record by record, stopping quietly where it is cut off."""
    check_magic(path)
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
        images_left, images_right: [T, 64, 64, 3] uint8 eye images.
        joint_angles_rad, joint_velocities_rad_s, joint_torques_nm: [T, 14] measured joint state.
        commanded_angles_rad: [T, 14] the targets the impedance controller tracked.
        impedance_mode: [T] ``"soft"`` / ``"hard"``.
        command_targets_rad: [T, 14] what the source asked for (before rate limiting).
        teleop_input: [T] the operator's raw input per step (a dict or None).
        events: [T] lists of events (mode switch, phase, contact begin/end) per step.
        contacts: [T] lists of ``{"robot_part", "other_part", "force_n"}`` per step.
        end: How recording stopped (None if it did not stop normally).
        recovery: Set on a recovered file.
    """

    path: Path
    metadata: EpisodeMetadata
    status: EpisodeStatus
    step: np.ndarray
    time_s: np.ndarray
    images_left: np.ndarray
    images_right: np.ndarray
    joint_angles_rad: np.ndarray
    joint_velocities_rad_s: np.ndarray
    joint_torques_nm: np.ndarray
    commanded_angles_rad: np.ndarray
    impedance_mode: np.ndarray
    command_targets_rad: np.ndarray
    teleop_input: list[dict[str, Any] | None]
    events: list[list[dict[str, Any]]]
    contacts: list[list[dict[str, Any]]]
    end: EpisodeEnd | None = None
    recovery: RecoveryInfo | None = None

    @property
    def steps(self) -> int:
        return int(self.step.shape[0])


def _complete_steps(records: FileRecords) -> tuple[list[int], dict[str, dict[int, bytes]]]:
    topic_of = {cid: c.topic for cid, c in records.channels.items()}
    by_topic: dict[str, dict[int, bytes]] = {}
    for message in records.messages:
        topic = topic_of.get(message.channel_id)
        if topic is not None:
            by_topic.setdefault(topic, {})[message.sequence] = message.data
    required = [by_topic.get(topic, {}) for topic in ch.STEP_TOPICS]
    steps = sorted(set.intersection(*(set(d) for d in required))) if required else []
    return steps, by_topic


def count_complete_steps(records: FileRecords) -> int:
    return len(_complete_steps(records)[0])


def read_episode(path: str | os.PathLike) -> EpisodeData:
    """Read an episode file (complete, recovered or truncated) into aligned arrays.

    Raises:
        FileNotFoundError: No such file.
        NotAnEpisodeFile: Not MCAP, or not recorded by the studio.
        EpisodeFileCorrupt: Its messages cannot be decoded.
    """
    path = Path(path)
    records = read_records(path)
    metadata, end, recovery = _metadata_of(records.metadata)
    status: EpisodeStatus = "recovered" if recovery is not None else ("complete" if records.complete else "truncated")
    steps, by_topic = _complete_steps(records)
    n = len(steps)
    size = metadata.image_size_px
    n_joints = len(metadata.joint_names)
    images_left = np.empty((n, size, size, 3), np.uint8)
    images_right = np.empty((n, size, size, 3), np.uint8)
    angles, velocities, torques, commanded, targets = (np.empty((n, n_joints)) for _ in range(5))
    modes: list[str] = []
    time_s = np.empty(n)
    inputs: list[dict[str, Any] | None] = []
    events: list[list[dict[str, Any]]] = []
    contacts: list[list[dict[str, Any]]] = []
    try:
        for i, s in enumerate(steps):
            images_left[i] = ch.decode_image(by_topic[ch.LEFT_IMAGE][s])
            images_right[i] = ch.decode_image(by_topic[ch.RIGHT_IMAGE][s])
            angles[i], velocities[i], torques[i] = ch.decode_joint_states(by_topic[ch.JOINT_STATES][s])
            commanded[i] = ch.decode_joint_positions(by_topic[ch.JOINT_COMMANDS][s])
            modes.append(json.loads(by_topic[ch.IMPEDANCE_MODE][s])["mode"])
            teleop = json.loads(by_topic[ch.TELEOP_INPUT][s]) if s in by_topic.get(ch.TELEOP_INPUT, {}) else None
            targets[i] = teleop["joint_targets_rad"] if teleop else np.nan
            inputs.append(teleop["input"] if teleop else None)
            step_events = json.loads(by_topic[ch.EVENTS][s]) if s in by_topic.get(ch.EVENTS, {}) else {}
            events.append(step_events.get("events", []))
            contacts.append(step_events.get("contacts", []))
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
        command_targets_rad=targets, teleop_input=inputs, events=events, contacts=contacts,
        end=end, recovery=recovery,
    )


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
