"""The episode library's boundary types: what the index holds, what the CLI prints as JSON."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from studio.episodes.labels import EpisodeLabels
from studio.recording.metadata import SEED_MAX_STORED

EpisodeStatus = Literal["complete", "recovered"]


class EpisodeSummary(BaseModel):
    """One indexed episode.

    Attributes:
        id: The episode id (the file's stem).
        file: Path of the ``.mcap`` file relative to the data folder (``trash/..`` when deleted).
        created: When recording began (UTC).
        duration_s: Episode time from the first to the last step.
        steps: Control steps readable from the file.
        bed_height_cm, source, seed, operator, software_version, model_hash: From the file's metadata.
        status: ``complete``, or ``recovered`` (rebuilt from a truncated file).
        deleted: In the trash (restorable).
        size_bytes: File size.
        labels: The reviewer's labels.
        labels_revision: The labels' revision: 0 = never changed, +1 for each change (see
            :meth:`~studio.episodes.library.EpisodeLibrary.label`'s ``expected_revision``).
    """

    model_config = ConfigDict(frozen=True)

    id: str
    file: str
    created: datetime
    duration_s: float
    steps: int
    bed_height_cm: float
    source: str
    seed: int | None = Field(default=None, ge=0, le=SEED_MAX_STORED)
    operator: str = ""
    software_version: str = ""
    model_hash: str | None = None
    status: EpisodeStatus
    deleted: bool = False
    size_bytes: int = 0
    labels: EpisodeLabels = EpisodeLabels()
    labels_revision: int = Field(default=0, ge=0)


class EpisodeListItem(BaseModel):
    """One entry of ``studio episodes list --json``."""

    id: str
    file: str
    steps: int
    bed_height_cm: float
    source: str
    status: EpisodeStatus
    labels: EpisodeLabels
    labels_revision: int


class EpisodeList(BaseModel):
    """``studio episodes list --json``: ``{"episodes": [...], "total": N}``.

    ``total`` counts every episode matching the filters; ``episodes`` is all of them, or the
    page that ``--offset`` / ``--limit`` asked for.
    """

    episodes: list[EpisodeListItem]
    total: int
