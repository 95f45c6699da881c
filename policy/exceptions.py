"""Errors of the policy package; each message is one line saying what was expected and what came."""

from __future__ import annotations


class PolicyError(Exception):
    """Base class for policy errors."""


class EmptySelection(PolicyError):
    """No episode matches the selection (ids, split, success, tags, source)."""


class MismatchedEpisodes(PolicyError):
    """Episodes that cannot form one dataset: too short, other image size, other joints."""


class CheckpointError(PolicyError):
    """A checkpoint that is missing, unreadable, or not one the studio wrote."""


class RunDirError(PolicyError):
    """A run folder that cannot be used (exists without --resume, or cannot be resumed)."""


class DisagreeingDrives(PolicyError):
    """Checkpoints driven together (an ensemble) whose metadata name different values of one drive setting.

    Attributes:
        setting: The :class:`~policy.drive.DriveSettings` field they disagree on.
    """

    def __init__(self, message: str, setting: str) -> None:
        super().__init__(message)
        self.setting = setting


class ProbeError(ValueError):
    """The episodes cannot be probed (one bed height only, windows outside the sequences)."""
