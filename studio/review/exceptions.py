"""Errors raised while replaying or judging a recorded episode."""

from __future__ import annotations


class ReviewError(Exception):
    """Base class for review errors."""


class ReplayError(ReviewError):
    """A recording that does not fit the world's model (joints, bodies), or a step it lacks."""
