"""The episode library: index, labels, soft delete, export (see :class:`EpisodeLibrary`)."""

from studio.episodes.exceptions import EpisodeConflict, EpisodeLibraryError, EpisodeNotFound, InvalidEpisodeRef
from studio.episodes.export import ExportResult
from studio.episodes.labels import EpisodeLabels
from studio.episodes.library import DEFAULT_DATA_DIR, EpisodeLibrary
from studio.episodes.models import EpisodeSummary

__all__ = ["DEFAULT_DATA_DIR", "EpisodeConflict", "EpisodeLabels", "EpisodeLibrary", "EpisodeLibraryError",
           "EpisodeNotFound", "EpisodeSummary", "ExportResult", "InvalidEpisodeRef"]
