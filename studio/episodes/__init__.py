"""The episode library: index, labels, soft delete, export (see :class:`EpisodeLibrary`)."""

from studio.episodes.exceptions import (EpisodeConflict, EpisodeLibraryError, EpisodeNotFound, InvalidEpisodeRef,
                                        StaleLabels)
from studio.episodes.export import ExportResult
from studio.episodes.labels import EpisodeLabels, Split
from studio.episodes.library import DEFAULT_DATA_DIR, EpisodeLibrary
from studio.episodes.models import EpisodeSummary
from studio.episodes.query import EpisodePage, EpisodeQuery

__all__ = ["DEFAULT_DATA_DIR", "EpisodeConflict", "EpisodeLabels", "EpisodeLibrary", "EpisodeLibraryError",
           "EpisodeNotFound", "EpisodePage", "EpisodeQuery", "EpisodeSummary", "ExportResult", "InvalidEpisodeRef",
           "Split", "StaleLabels"]
