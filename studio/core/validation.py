"""Pydantic validation errors as one line a user can act on: where, what was expected, what came.

One formatter for every boundary (HTTP bodies, pose-stream messages, command-line values,
files on disk), so a refusal reads the same wherever it happens. It takes the error list of a
:class:`pydantic.ValidationError` or of FastAPI's ``RequestValidationError`` (the same dicts,
with ``"body"`` leading the location).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

# Location parts that say where the framework found the value, not which field it is.
_FRAMEWORK_LOCATIONS = ("body",)
_SHOWN_INPUT_CHARS = 60


def shown(value: Any, limit: int = _SHOWN_INPUT_CHARS) -> str:
    """A value as JSON (repr for what JSON cannot hold), cut to ``limit`` characters."""
    if isinstance(value, (list, dict, str, int, float, bool, type(None))):
        try:
            text = json.dumps(value, allow_nan=True, default=str)
        except (TypeError, ValueError, RecursionError):
            text = repr(value)
    else:
        text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def error_location(error: Mapping[str, Any]) -> str:
    """The dotted field path of one error (``segments.LeftArm``), "" for the whole value."""
    return ".".join(str(p) for p in error.get("loc", ()) if p not in _FRAMEWORK_LOCATIONS)


def error_message(error: Mapping[str, Any]) -> str:
    """What one error says, without its location: a validator's own text as it wrote it."""
    if error.get("type") == "value_error":
        return str(error.get("ctx", {}).get("error", error.get("msg", ""))).removeprefix("Value error, ")
    return str(error.get("msg", ""))


def errors_line(errors: Sequence[Mapping[str, Any]]) -> str:
    """The first error as one line, with how many more there were.

    ``missing field 'seq'``, ``unexpected field 'x'``, ``malformed JSON: ...``,
    ``seq: expected an integer frame counter, got 1.5``, ``mode: Input should be 'soft' or 'hard',
    got "firm"``; `` (and 2 more problems)`` when there were others.
    """
    if not errors:
        return "invalid value"
    first = errors[0]
    loc = error_location(first)
    kind = first.get("type")
    if kind == "json_invalid":
        text = f"malformed JSON: {first.get('ctx', {}).get('error', first.get('msg'))}"
    elif kind == "missing":
        text = f"missing field {loc!r}"
    elif kind == "extra_forbidden":
        text = f"unexpected field {loc!r}"
    else:
        # a validator's own text already says what came; pydantic's says it only with the input
        text = f"{loc}: {error_message(first)}" if loc else error_message(first)
        if kind != "value_error" and "input" in first:
            text += f", got {shown(first['input'])}"
    more = len(errors) - 1
    if more:
        text += f" (and {more} more problem{'s' if more > 1 else ''})"
    return text


def validation_error_line(exc: Any) -> str:
    """``errors_line`` of anything with pydantic's ``errors()`` (ValidationError, RequestValidationError)."""
    try:
        errors = exc.errors(include_url=False)
    except TypeError:  # FastAPI's RequestValidationError.errors() takes no arguments
        errors = exc.errors()
    return errors_line(errors)
