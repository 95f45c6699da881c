"""Recording episodes as MCAP files, reading them back, and recovering crashed ones.

Public surface::

    EpisodeRecorder(path, metadata)   # a ControlLoop sink; .close() finishes the file
    read_episode(path) -> EpisodeData # aligned numpy arrays per step
    read_step_images(path, row)       # one step's eye images, through the file's indexes
    recover_episode(path)             # truncated -> complete, original kept
"""

from studio.recording.exceptions import (EpisodeFileCorrupt, EpisodeInUse, NotAnEpisodeFile, RecordingError,
                                         RecordingWriteError, StepOutOfRange)
from studio.recording.metadata import EpisodeEnd, EpisodeMetadata, RecoveryInfo
from studio.recording.reader import (EpisodeData, EpisodeFileInfo, inspect_episode, is_complete, read_episode,
                                     read_step_images)
from studio.recording.recovery import recover_episode
from studio.recording.writer import CHUNK_PERIOD_S, EpisodeRecorder

__all__ = [
    "CHUNK_PERIOD_S", "EpisodeData", "EpisodeEnd", "EpisodeFileCorrupt", "EpisodeFileInfo", "EpisodeInUse",
    "EpisodeMetadata", "EpisodeRecorder", "NotAnEpisodeFile", "RecordingError", "RecordingWriteError",
    "RecoveryInfo", "StepOutOfRange", "inspect_episode", "is_complete", "read_episode", "read_step_images",
    "recover_episode",
]
