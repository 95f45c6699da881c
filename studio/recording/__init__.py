"""Recording episodes as MCAP files, reading them back, and recovering crashed ones.

Public surface::

    EpisodeRecorder(path, metadata)   # a ControlLoop sink; .close() finishes the file
    read_episode(path) -> EpisodeData # aligned numpy arrays per step
    recover_episode(path)             # truncated -> complete, original kept
"""

from studio.recording.exceptions import (EpisodeFileCorrupt, EpisodeInUse, NotAnEpisodeFile, RecordingError,
                                         RecordingWriteError)
from studio.recording.metadata import EpisodeEnd, EpisodeMetadata, RecoveryInfo
from studio.recording.reader import EpisodeData, EpisodeFileInfo, inspect_episode, is_complete, read_episode
from studio.recording.recovery import recover_episode
from studio.recording.writer import CHUNK_PERIOD_S, EpisodeRecorder

__all__ = [
    "CHUNK_PERIOD_S", "EpisodeData", "EpisodeEnd", "EpisodeFileCorrupt", "EpisodeFileInfo", "EpisodeInUse",
    "EpisodeMetadata", "EpisodeRecorder", "NotAnEpisodeFile", "RecordingError", "RecordingWriteError",
    "RecoveryInfo", "inspect_episode", "is_complete", "read_episode", "recover_episode",
]
