"""Errors of the evaluation package."""

from __future__ import annotations


class TrialsFileError(ValueError):
    """A trials file that cannot be read, or is not `--trials-out` JSON lines (the message names the line)."""
