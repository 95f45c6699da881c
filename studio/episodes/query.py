"""Filtering, sorting and paging the library (:class:`EpisodeQuery` in, :class:`EpisodePage` out).

The index answers a query in SQL (see :meth:`studio.episodes.index.EpisodeIndex.query`), so
a page of a library of 10 000 episodes costs about as much as a page of 50.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from studio.core.validation import shown
from studio.episodes.labels import TAG_PATTERN
from studio.episodes.models import EpisodeSummary

SortColumn = Literal["id", "created", "source", "bed_height_cm", "steps", "duration_s", "status", "success",
                     "split", "tags", "notes"]
MAX_PAGE = 500


class EpisodeQuery(BaseModel):
    """Which episodes, in which order, which page.

    Filters combine with AND; a filter left None does not filter.

    Attributes:
        source: Recorded from this source (``scripted``, ``gizmo``, ...), exactly.
        success: ``yes``, ``no``, or ``unlabelled`` (not judged yet).
        split: ``train``, ``validation``, ``test``, or ``none`` (no split assigned).
        tag: Has this tag (exactly, case-sensitive).
        bed_height_min_cm, bed_height_max_cm: Bed height range, both ends included.
        status: ``live`` (default), ``trashed`` (in the trash), or ``all``.
        text: Case-insensitive substring of the notes (ASCII letters fold; ``%`` and ``_`` are literal).
        sort: Column to sort by; ``status`` sorts live before trashed, then complete before recovered;
            unlabelled success and unassigned split sort first ascending, episodes without tags too.
        order: ``asc`` or ``desc``; ties are broken by id in the same direction, so pages are stable.
        offset: Matching episodes to skip.
        limit: Page size, 1 to 500.
    """

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True)

    source: str | None = Field(default=None, max_length=200)
    success: Literal["yes", "no", "unlabelled"] | None = None
    split: Literal["train", "validation", "test", "none"] | None = None
    tag: str | None = None
    bed_height_min_cm: float | None = None
    bed_height_max_cm: float | None = None
    status: Literal["live", "trashed", "all"] = "live"
    text: str | None = Field(default=None, max_length=1000)
    sort: SortColumn = "created"
    order: Literal["asc", "desc"] = "asc"
    offset: int = Field(default=0, ge=0)
    limit: int = Field(default=50, ge=1, le=MAX_PAGE)

    @field_validator("tag")
    @classmethod
    def _check_tag(cls, tag: str | None) -> str | None:
        if tag is not None and not TAG_PATTERN.fullmatch(tag):
            raise ValueError(f"invalid tag {shown(tag)}: use 1-40 letters, digits or _.:- (starting with a letter or digit)")
        return tag

    @field_validator("bed_height_min_cm", "bed_height_max_cm")
    @classmethod
    def _finite(cls, value: float | None) -> float | None:
        if value is not None and not math.isfinite(value):
            raise ValueError(f"expected a finite bed height in cm, got {value}")
        return value

    @model_validator(mode="after")
    def _range(self) -> "EpisodeQuery":
        low, high = self.bed_height_min_cm, self.bed_height_max_cm
        if low is not None and high is not None and low > high:
            raise ValueError(f"bed height range is empty: min {low:g} cm is above max {high:g} cm")
        return self


class EpisodePage(BaseModel):
    """One page of a query's matches.

    Attributes:
        total: Episodes matching the filters (all pages).
        offset, limit: The page asked for.
        episodes: This page's episodes, in the query's order (at most ``limit``).
        sources: Every source in the library (live and trashed), sorted: for a filter menu.
        tags: Every tag in the library (live and trashed), sorted: for a filter menu.
    """

    model_config = ConfigDict(frozen=True)

    total: int
    offset: int
    limit: int
    episodes: list[EpisodeSummary]
    sources: list[str]
    tags: list[str]
