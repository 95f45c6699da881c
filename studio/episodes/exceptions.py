"""Errors of the episode library; each message is one line a user can act on."""

from __future__ import annotations


class EpisodeLibraryError(Exception):
    """Base class for episode library errors."""


class InvalidEpisodeRef(EpisodeLibraryError, ValueError):
    """An episode id that is not a safe name, or a path outside the data folder."""


class EpisodeNotFound(EpisodeLibraryError, KeyError):
    """No episode with that id in the data folder."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class EpisodeConflict(EpisodeLibraryError):
    """The operation would overwrite another episode (e.g. restoring over a live one)."""


class StaleLabels(EpisodeConflict):
    """A label change based on labels that someone else has changed since (compare revisions and reload)."""

    def __init__(self, episode_id: str, current: int, expected: int) -> None:
        super().__init__(f"the labels of episode {episode_id} were changed meanwhile (current revision {current}, "
                         f"yours {expected}); reload them and try again")
        self.episode_id = episode_id
        self.current = current
        self.expected = expected
