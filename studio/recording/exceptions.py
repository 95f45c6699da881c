"""Errors raised while recording, reading or recovering episode files."""

from __future__ import annotations


class RecordingError(Exception):
    """Base class for recording errors."""


class RecordingWriteError(RecordingError):
    """Writing an episode failed (e.g. disk full); recording stopped, the partial file is kept.

    Attributes:
        path: The episode file, readable up to the last chunk that reached the disk.
        steps_written: Steps handed to the recorder before the failure.
    """

    def __init__(self, message: str, path: str, steps_written: int) -> None:
        super().__init__(message)
        self.path = path
        self.steps_written = steps_written


class NotAnEpisodeFile(RecordingError):
    """A file that is not an MCAP file, or an MCAP file the studio did not record."""


class EpisodeFileCorrupt(RecordingError):
    """An episode file whose contents cannot be read back."""


class EpisodeInUse(RecordingError):
    """The file is locked by a process that is still writing it."""


class StepOutOfRange(RecordingError, IndexError):
    """A step row that the episode does not have."""
