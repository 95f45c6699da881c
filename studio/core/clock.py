"""The one wall clock of the studio's records: timezone-aware UTC."""

from __future__ import annotations

from datetime import datetime, timezone


def utc_now() -> datetime:
    """Now, in UTC, timezone-aware (what every timestamp written to disk or the wire uses)."""
    return datetime.now(timezone.utc)
