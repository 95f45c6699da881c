"""Episode ids: short, sortable, and safe to use as a file name."""

from __future__ import annotations

import re
import secrets
from datetime import datetime

from studio.core.clock import utc_now
from studio.episodes.exceptions import InvalidEpisodeRef

EPISODE_ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


def new_episode_id(now: datetime | None = None) -> str:
    """``YYYYMMDD-HHMMSS-xxxx`` (UTC time, 4 random hex digits), e.g. ``20250301-142210-a3f9``."""
    now = now or utc_now()
    return f"{now:%Y%m%d-%H%M%S}-{secrets.token_hex(2)}"


def is_episode_id(value: str) -> bool:
    return isinstance(value, str) and EPISODE_ID_PATTERN.fullmatch(value) is not None


def validate_episode_id(value: str) -> str:
    """Return ``value`` if it is a safe episode id, else raise :class:`InvalidEpisodeRef`."""
    if not is_episode_id(value):
        shown = value if isinstance(value, str) and len(value) <= 80 else f"{str(value)[:77]}..."
        raise InvalidEpisodeRef(
            f"invalid episode id {shown!r}: use 1-64 letters, digits, '-' or '_' (starting with a letter or digit)")
    return value
