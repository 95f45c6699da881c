"""The command line's one kind of user-facing error, and pydantic errors as one line."""

from __future__ import annotations

from pydantic import ValidationError


class CommandError(Exception):
    """A user-facing error: printed as one line, exit code 2."""


def option_error(exc, options: dict[str, str], model_level: str) -> CommandError:
    """A settings model's first pydantic validation error as "OPTION: message": ``options`` maps
    field names to the command-line options they come from, ``model_level`` names the field a
    model-wide check (no field in its location) is about."""
    first = exc.errors()[0]
    field = str(first["loc"][0]) if first["loc"] else model_level
    return CommandError(f"{options.get(field, 'a setting')}: {first['msg'].removeprefix('Value error, ')}")


def one_line(exc: Exception) -> str:
    """A pydantic error as one readable line."""
    if isinstance(exc, ValidationError):
        parts = []
        for error in exc.errors():
            where = ".".join(str(p) for p in error["loc"])
            parts.append(f"{where}: {error['msg']}" if where else error["msg"])
        return "; ".join(parts)
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
