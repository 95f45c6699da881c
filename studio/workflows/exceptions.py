"""Errors of the workflows."""

from __future__ import annotations


class RecipeError(Exception):
    """A recipe cannot go on: a step's command failed, or its folder was made by another recipe.

    The message is one line saying which step and what to do about it.
    """
