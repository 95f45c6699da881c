"""The id a browser tab picks for itself, sent as ``X-Studio-Client`` or ``?client_id=``."""

from __future__ import annotations

import re

from studio.server.exceptions import StudioServerError

CLIENT_ID_RE = re.compile(r"^[A-Za-z0-9_-]{4,64}$")


def client_id(value: str | None) -> str | None:
    """``value`` if it is a well-formed client id, None when absent.

    Raises:
        StudioServerError: Present but not 4-64 letters, digits, '-' or '_' (HTTP 400).
    """
    if value is None or value == "":
        return None
    if not CLIENT_ID_RE.match(value):
        raise StudioServerError(f"client id must be 4-64 letters, digits, '-' or '_', got {value[:80]!r}")
    return value
