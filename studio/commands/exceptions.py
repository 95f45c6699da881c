"""The command line's one kind of user-facing error, and pydantic errors as one line."""

from __future__ import annotations

from pydantic import ValidationError

from studio.core.validation import error_message, validation_error_line


class CommandError(Exception):
    """A user-facing error: printed as one line, exit code 2."""


def option_error(exc, options: dict[str, str], model_level: str) -> CommandError:
    """A settings model's first pydantic validation error as "OPTION: message": ``options`` maps
    field names to the command-line options they come from, ``model_level`` names the field a
    model-wide check (no field in its location) is about."""
    first = exc.errors()[0]
    field = str(first["loc"][0]) if first["loc"] else model_level
    return CommandError(f"{options.get(field, 'a setting')}: {error_message(first)}")


def one_line(exc: Exception) -> str:
    """An error as one readable line: a pydantic error through the studio's one formatter,
    anything else its message's first line."""
    if isinstance(exc, ValidationError):
        return validation_error_line(exc)
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
