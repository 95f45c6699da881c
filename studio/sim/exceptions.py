"""Errors raised by the simulated world."""


class WorldError(Exception):
    """Base class for simulation errors."""


class InvalidCommand(WorldError):
    """A command that cannot be applied (wrong length, non-finite values)."""


class InvalidSetting(WorldError):
    """A world setting outside what the world supports (e.g. bed height out of range)."""
