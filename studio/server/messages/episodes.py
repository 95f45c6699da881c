"""The Episodes view's API bodies: one episode for review, label changes, the 3D replay, export.

The library's own models travel as they are (:class:`~studio.episodes.models.EpisodeSummary`,
:class:`~studio.episodes.query.EpisodePage`, the checker's
:class:`~studio.review.proposal.Proposal`, the plot arrays
:class:`~studio.review.series.EpisodeSeries`): one definition from the index to the wire.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from studio.episodes.labels import Split
from studio.episodes.models import EpisodeSummary
from studio.episodes.query import EpisodeQuery
from studio.review.proposal import Proposal


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class EpisodeEvent(BaseModel):
    """A discrete happening at a row of the episode: an impedance switch or a phase the source announced."""

    row: int
    type: str
    value: str


class EpisodeDetail(BaseModel):
    """One episode as the review opens it: the index row (labels and their revision), what the
    success checker proposes, the recorded discrete events, and where its files are."""

    summary: EpisodeSummary
    proposal: Proposal
    events: list[EpisodeEvent]
    placement: dict[str, float]
    image_size_px: int
    has_mannequin_poses: bool
    download_url: str


class LabelsUpdate(_Request):
    """Change some labels of one episode. ``revision`` is the labels' revision the change was based
    on (from the episode's summary): if someone changed them meanwhile the change is refused (409).

    Fields left out stay as they are; ``success: null`` means unknown, ``split: null`` unassigned.
    """

    revision: int = Field(ge=0)
    success: bool | None = None
    split: Split | None = None
    tags: list[str] | None = Field(default=None, max_length=50)
    notes: str | None = Field(default=None, max_length=10_000)
    phase_boundary_step: int | None = Field(default=None, ge=0)


class ReplayRequest(_Request):
    """Show an episode in the 3D view (the live robot holds still until the replay ends)."""

    episode_id: str = Field(min_length=1, max_length=200)
    step: int = Field(default=0, ge=0)


class ReplaySeek(_Request):
    step: int = Field(ge=0)


class ExportRequest(_Request):
    """Export the episodes a filter matches (the view's current filter) as EIPL ``.npz``."""

    query: EpisodeQuery = Field(default_factory=EpisodeQuery)
    name: str = Field(default="export", pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$",
                      description="file name in the data folder's exports/ (no path)")
    steps: int | None = Field(default=None, ge=1)


class ExportResponse(BaseModel):
    file: str
    episodes: int
    steps: int
    longest_steps: int = Field(description="the longest episode's steps: above ``steps``, the longer episodes "
                                           "were cut to the shortest's length (EIPL's arrays are one length)")
    download_url: str
