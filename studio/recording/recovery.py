"""Crash recovery: rebuild a truncated episode file into a complete, indexed one.

A file without a footer that no process holds locked was cut off (SIGKILL, power loss,
disk full). Everything readable is copied into a new file with a ``studio.recovery``
metadata record; that file atomically takes the original's name, and the truncated
original is kept byte for byte under ``recovered/`` (hard-linked, so no data is copied
and none is ever deleted).
"""

from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from studio import __version__
from studio.recording.exceptions import EpisodeInUse, NotAnEpisodeFile, RecordingError
from studio.recording.metadata import EPISODE_RECORD, RECOVERY_RECORD, RecoveryInfo
from studio.recording.reader import count_complete_steps, read_records

RECOVERED_DIR = "recovered"
TEMP_SUFFIX = ".recovering"


def is_locked(path: str | os.PathLike) -> bool:
    """True while a recorder (in any process) holds the file open for writing."""
    with open(path, "rb") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    return False


def temp_path_for(path: Path) -> Path:
    return path.with_name(f".{path.name}{TEMP_SUFFIX}")


def recover_episode(path: str | os.PathLike, data_dir: str | os.PathLike | None = None) -> RecoveryInfo:
    """Rebuild the truncated episode file ``path`` in place; keep the original in ``recovered/``.

    Args:
        path: A truncated episode file.
        data_dir: The data folder whose ``recovered/`` keeps the original (default: the file's folder).

    Returns:
        What was recovered.

    Raises:
        EpisodeInUse: A recorder still holds the file.
        NotAnEpisodeFile: Not MCAP or not a studio episode (left untouched).
        RecordingError: The file is complete already, or the rebuilt file cannot be written.
    """
    path = Path(path)
    data_dir = Path(data_dir) if data_dir is not None else path.parent
    with open(path, "rb") as lock_file:
        try:
            fcntl.flock(lock_file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            raise EpisodeInUse(f"{path.name} is being recorded by another process") from exc
        records = read_records(path)
        if not any(m.name == EPISODE_RECORD for m in records.metadata):
            raise NotAnEpisodeFile(f"{path.name} is an MCAP file the studio did not record")
        if records.complete:
            raise RecordingError(f"{path.name} is complete; nothing to recover")
        size = path.stat().st_size
        partial = _free_name(data_dir / RECOVERED_DIR, f"{path.name}.partial", size)
        info = RecoveryInfo(steps=count_complete_steps(records), messages=len(records.messages),
                            original_bytes=size, partial_file=str(partial.relative_to(data_dir)))
        temp = temp_path_for(path)
        try:
            _write_rebuilt(temp, records, info)
            partial.parent.mkdir(parents=True, exist_ok=True)
            if not partial.exists():
                try:
                    os.link(path, partial)
                except OSError:
                    shutil.copy2(path, partial)
            os.replace(temp, path)
            _fsync_dir(path.parent)
        except OSError as exc:
            temp.unlink(missing_ok=True)
            raise RecordingError(f"cannot recover {path.name}: {exc.strerror or exc}; the file is left as it was") from exc
    return info


def _free_name(folder: Path, name: str, size: int) -> Path:
    """``folder/name``, or a numbered variant if a different file holds that name already."""
    candidate, n = folder / name, 1
    while candidate.exists() and candidate.stat().st_size != size:
        candidate, n = folder / f"{name}.{n}", n + 1
    return candidate


def _write_rebuilt(temp: Path, records, info: RecoveryInfo) -> None:
    with open(temp, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"repositioning-studio/{__version__} recovery {LIBRARY_IDENTIFIER}")
        for record in records.metadata:
            writer.add_metadata(record.name, dict(record.metadata))
        writer.add_metadata(RECOVERY_RECORD, info.to_mcap())
        schema_ids = {0: 0}
        for old_id, schema in sorted(records.schemas.items()):
            schema_ids[old_id] = writer.register_schema(schema.name, schema.encoding, schema.data)
        channel_ids = {}
        for old_id, channel in sorted(records.channels.items()):
            channel_ids[old_id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                          schema_ids.get(channel.schema_id, 0), dict(channel.metadata))
        for message in records.messages:
            if message.channel_id in channel_ids:
                writer.add_message(channel_ids[message.channel_id], message.log_time, message.data,
                                   message.publish_time, sequence=message.sequence)
        writer.finish()
        f.flush()
        os.fsync(f.fileno())


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
