"""The server's view of the recorder: open an episode in the library, count its steps, close it.

The control thread attaches the handle as ``ControlLoop.sink`` (the one recording path,
the same one ``studio demo`` uses) and closes it on stop, on the step limit, on reset, or
when the server stops.
"""

from __future__ import annotations

from typing import Protocol

from studio.control.loop import StepRecord
from studio.episodes.library import EpisodeLibrary
from studio.recording.exceptions import RecordingError


class RecordingHandle(Protocol):
    """A recording in progress (``studio.recording.writer.EpisodeRecorder`` fits)."""

    episode_id: str
    steps: int
    error: Exception | None

    def write_step(self, record: StepRecord) -> None: ...

    def close(self, stop_reason: str = "finished") -> object: ...


class RecorderFactory(Protocol):
    def __call__(self, *, bed_height_cm: float, source: str, seed: int | None, operator: str,
                 notes: str, model_hash: str | None = None) -> RecordingHandle: ...


class LibraryRecording:
    """One episode being recorded into an :class:`EpisodeLibrary`.

    A write error (disk full) is kept in :attr:`error` instead of propagating into the
    control loop: the loop keeps the robot going, the control thread sees the error after
    the step and stops the recording with a clear message; the file stays readable.
    """

    def __init__(self, library: EpisodeLibrary, notes: str, **metadata) -> None:
        self._library = library
        self._recorder = library.new_recording(**metadata)
        self._notes = notes
        self.episode_id: str = self._recorder.metadata.episode_id
        self.error: Exception | None = None

    @property
    def steps(self) -> int:
        return self._recorder.steps

    def write_step(self, record: StepRecord) -> None:
        if self.error is not None:
            return
        try:
            self._recorder.write_step(record)
        except (RecordingError, OSError) as exc:
            self.error = exc

    def close(self, stop_reason: str = "finished") -> object:
        if self.error is not None:
            self._recorder.abort()
            raise self.error
        path = self._recorder.close(stop_reason)
        if self._notes:
            self._library.label(self.episode_id, notes=self._notes)
        return path


def library_recorder_factory(library: EpisodeLibrary) -> RecorderFactory:
    """A factory that records into ``library`` (the server's data folder)."""

    def open_recording(*, bed_height_cm: float, source: str, seed: int | None, operator: str,
                       notes: str, model_hash: str | None = None) -> RecordingHandle:
        return LibraryRecording(library, notes, bed_height_cm=bed_height_cm, source=source, seed=seed,
                                operator=operator, model_hash=model_hash)

    return open_recording
