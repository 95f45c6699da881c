"""The episode recorder: a :class:`~studio.control.loop.StepSink` that writes one MCAP file.

The file is written while the episode runs: every step's messages go into a zstd chunk
that is closed and flushed to the operating system at least every ``CHUNK_PERIOD_S`` of
episode time and of wall time (a background timer covers a loop that stalls), so a killed
process loses at most that much. The file is ``flock``-ed while it is written, which is how
recovery tells a crashed file from one still being recorded.
"""

from __future__ import annotations

import errno
import fcntl
import io
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from studio import __version__
from studio.control.loop import StepRecord
from studio.recording.channels import StepEncoder, register_channels
from studio.recording.exceptions import RecordingError, RecordingWriteError
from studio.recording.metadata import END_RECORD, EPISODE_RECORD, EpisodeEnd, EpisodeMetadata, datetime_to_ns

#: a chunk is closed (compressed, written, flushed) at least this often, in episode and wall time
CHUNK_PERIOD_S = 0.5
#: size bound only as a backstop; chunks are closed by time long before (one step is ~26 kB)
CHUNK_SIZE_BYTES = 8 * 1024 * 1024
#: how often the background timer looks for a stalled chunk and fsyncs what was flushed
_TIMER_PERIOD_S = 0.2
_FSYNC_PERIOD_S = 1.0


class _EpisodeFile:
    """The episode file's byte stream (buffered, locked); every write to disk goes through here."""

    def __init__(self, path: Path) -> None:
        self._raw = open(path, "xb", buffering=0)  # never overwrite an existing episode
        try:
            fcntl.flock(self._raw.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._raw.close()
            raise
        self._buffered = io.BufferedWriter(self._raw, buffer_size=1024 * 1024)

    def write(self, data) -> int:
        return self._buffered.write(data)

    def tell(self) -> int:
        return self._buffered.tell()

    def flush(self) -> None:
        self._buffered.flush()

    def fsync(self) -> None:
        os.fsync(self._raw.fileno())

    def close(self) -> None:
        """Flush what is buffered if the disk takes it, then close (which releases the lock)."""
        try:
            self._buffered.close()
        except OSError:
            pass
        finally:
            self._raw.close()


class EpisodeRecorder:
    """Records one episode, step by step, into ``path``; attach it as ``ControlLoop.sink``.

    Args:
        path: The new file (must not exist).
        metadata: The episode's metadata, written first.
        on_close: Called with the recorder once the file is complete (the library indexes it).

    Raises:
        RecordingError: The file exists already or cannot be created.
    """

    def __init__(self, path: str | os.PathLike, metadata: EpisodeMetadata,
                 on_close: Callable[["EpisodeRecorder"], None] | None = None) -> None:
        self.path = Path(path)
        self.metadata = metadata
        self.steps = 0
        self.first_time_s: float | None = None
        self.last_time_s: float | None = None
        self.error: RecordingWriteError | None = None
        self.closed = False
        self._on_close = on_close
        self._lock = threading.Lock()
        self._start_ns = datetime_to_ns(metadata.created)
        self._encoder = StepEncoder(metadata.joint_names)
        self._pending_since: float | None = None  # wall time of the oldest unflushed step
        self._chunk_start_time_s = 0.0
        self._last_fsync = time.monotonic()
        self._dirty_since_fsync = False
        try:
            self._file = _EpisodeFile(self.path)
        except FileExistsError as exc:
            raise RecordingError(f"episode file {self.path} exists already") from exc
        except OSError as exc:
            raise RecordingError(f"cannot create episode file {self.path}: {exc.strerror or exc}") from exc
        try:
            self._writer = Writer(self._file, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD)
            self._writer.start(profile="", library=f"repositioning-studio/{__version__} {LIBRARY_IDENTIFIER}")
            self._writer.add_metadata(EPISODE_RECORD, metadata.to_mcap())
            self._channels = register_channels(self._writer)
            self._writer.flush()
        except OSError as exc:
            self._fail(exc)
            raise self.error from exc
        self._stop_timer = threading.Event()
        # its own descriptor (not a dup: that would share, and prolong, the writer's flock)
        fsync_fd = os.open(self.path, os.O_WRONLY)
        self._timer = threading.Thread(target=self._timer_loop, args=(fsync_fd,), name=f"recorder-{self.path.stem}",
                                       daemon=True)
        self._timer.start()

    @property
    def episode_id(self) -> str:
        return self.metadata.episode_id

    # ------------------------------------------------------------------ sink
    def write_step(self, record: StepRecord) -> None:
        """Append one control step; raises :class:`RecordingWriteError` if the file cannot be written."""
        with self._lock:
            if self.error is not None:
                raise self.error
            if self.closed:
                raise RecordingError(f"episode {self.path.name} is closed; start a new recording")
            obs = record.observation
            stamp_ns = self._start_ns + int(round(obs.time_s * 1e9))
            try:
                for topic, data in self._encoder.encode(record, stamp_ns):
                    self._writer.add_message(self._channels[topic], stamp_ns, data, stamp_ns, sequence=obs.step)
                self.steps += 1
                if self.first_time_s is None:
                    self.first_time_s = self._chunk_start_time_s = obs.time_s
                self.last_time_s = obs.time_s
                now = time.monotonic()
                if self._pending_since is None:
                    self._pending_since = now
                if (obs.time_s - self._chunk_start_time_s >= CHUNK_PERIOD_S - 1e-9
                        or now - self._pending_since >= CHUNK_PERIOD_S):
                    self._close_chunk()
                    self._chunk_start_time_s = obs.time_s
            except OSError as exc:
                self._fail(exc)
                raise self.error from exc

    def _close_chunk(self) -> None:
        self._writer.flush()
        self._pending_since = None
        self._dirty_since_fsync = True

    def _timer_loop(self, fsync_fd: int) -> None:
        """Close a chunk a stalled loop left open, and fsync once a second, off the loop's path."""
        try:
            while not self._stop_timer.wait(_TIMER_PERIOD_S):
                with self._lock:
                    if self.closed or self.error is not None:
                        return
                    now = time.monotonic()
                    try:
                        if self._pending_since is not None and now - self._pending_since >= CHUNK_PERIOD_S:
                            self._close_chunk()
                    except OSError as exc:
                        self._fail(exc)
                        return
                    fsync_due = self._dirty_since_fsync and now - self._last_fsync >= _FSYNC_PERIOD_S
                    if fsync_due:
                        self._last_fsync, self._dirty_since_fsync = now, False
                if fsync_due:  # outside the lock: a slow disk must not stall the control loop
                    try:
                        os.fsync(fsync_fd)
                    except OSError:
                        pass  # a failing disk shows up as an error on the next write
        finally:
            os.close(fsync_fd)

    # ------------------------------------------------------------- finishing
    @property
    def duration_s(self) -> float:
        if self.first_time_s is None or self.last_time_s is None:
            return 0.0
        return self.last_time_s - self.first_time_s

    def close(self, stop_reason: str = "finished") -> Path:
        """Finish the file (summary, indexes, footer), fsync it and hand it to ``on_close``."""
        with self._lock:
            if self.error is not None:
                raise self.error
            if self.closed:
                return self.path
            try:
                end = EpisodeEnd(steps=self.steps, duration_s=self.duration_s, stop_reason=stop_reason)
                self._writer.add_metadata(END_RECORD, end.to_mcap())
                self._writer.finish()
                self._file.flush()
                self._file.fsync()
            except OSError as exc:
                self._fail(exc)
                raise self.error from exc
            self.closed = True
            self._stop_timer.set()
            self._file.close()
        if self._on_close is not None:
            self._on_close(self)
        return self.path

    def abort(self) -> None:
        """Stop without a footer, keeping every step handed over so far on disk (recovered on
        the next start). A no-op after a write error or :meth:`close`."""
        with self._lock:
            if self.closed:
                return
            try:
                self._writer.flush()
            except OSError as exc:
                self._fail(exc)
                return
            self.closed = True
            self._stop_timer.set()
            self._file.close()

    def _fail(self, exc: OSError) -> None:
        what = "disk full" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else (exc.strerror or str(exc))
        self.error = RecordingWriteError(
            f"{what} while writing {self.path}: recording stopped after {self.steps} steps; "
            "the partial file is kept and is recovered on the next start",
            str(self.path), self.steps)
        self.closed = True
        if hasattr(self, "_stop_timer"):
            self._stop_timer.set()
        self._file_close_quietly()

    def _file_close_quietly(self) -> None:
        file = getattr(self, "_file", None)
        if file is not None:
            try:
                file.close()
            except OSError:
                pass

    def __enter__(self) -> "EpisodeRecorder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        """Finish the file whatever stopped the episode (what was recorded is good data)."""
        if self.error is not None or self.closed:
            return
        if exc_type is None:
            self.close()
        else:
            try:
                self.close(stop_reason="interrupted" if issubclass(exc_type, KeyboardInterrupt) else "error")
            except RecordingError:
                pass  # the original exception is the one to report
