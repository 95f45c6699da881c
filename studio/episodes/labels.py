"""Episode labels and their sidecar file ``<id>.labels.json`` beside the episode.

The sidecar is the labels' home on disk: the SQLite index is rebuilt from the episode
files and their sidecars, so labels survive ``studio episodes reindex``.
"""

from __future__ import annotations

import json
import os
import re
from datetime import datetime
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from studio.core.clock import utc_now
from studio.core.validation import shown, validation_error_line

LABELS_SUFFIX = ".labels.json"
TAG_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.:-]{0,39}")

Split = Literal["train", "validation", "test"]
"""``test`` episodes are held out: training neither trains nor validates on them."""


class EpisodeLabels(BaseModel):
    """What a reviewer says about an episode.

    Attributes:
        success: Did the demonstration succeed (None = not judged yet).
        phase_boundary_step: First step of the lift phase (reach -> lift), if marked.
        notes: Free text.
        split: ``train``, ``validation`` or ``test`` (held out; None = not assigned).
        tags: Short labels (letters, digits, ``_.:-``), no duplicates.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    success: bool | None = None
    phase_boundary_step: int | None = Field(default=None, ge=0)
    notes: str = Field(default="", max_length=10_000)
    split: Split | None = None
    tags: tuple[str, ...] = ()

    @field_validator("tags")
    @classmethod
    def _clean_tags(cls, tags: tuple[str, ...]) -> tuple[str, ...]:
        bad = [t for t in tags if not TAG_PATTERN.fullmatch(t)]
        if bad:
            raise ValueError(f"invalid tag(s) {shown(bad)}: use 1-40 letters, digits or _.:- (starting with a letter or digit)")
        return tuple(dict.fromkeys(tags))


class LabelsFile(BaseModel):
    """The sidecar's content.

    Attributes:
        version: The file format.
        episode_id: Whose labels.
        updated: When they were last written.
        revision: How many times the labels were changed (0 in sidecars written before revisions);
            a change based on an older revision is refused (:class:`~studio.episodes.exceptions.StaleLabels`).
        labels: The labels.
    """

    model_config = ConfigDict(extra="ignore")

    version: Literal[1] = 1
    episode_id: str
    updated: datetime = Field(default_factory=utc_now)
    revision: int = Field(default=0, ge=0)
    labels: EpisodeLabels


def labels_path(episode_path: Path) -> Path:
    return episode_path.with_name(episode_path.stem + LABELS_SUFFIX)


def read_labels(episode_path: Path) -> tuple[LabelsFile | None, str | None]:
    """The sidecar (None if there is none) and a warning if it cannot be read."""
    path = labels_path(episode_path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None, None
    except OSError as exc:
        return None, f"cannot read {path.name}: {exc.strerror or exc}; labels ignored"
    try:
        return LabelsFile.model_validate_json(text), None
    except ValidationError as exc:
        first = validation_error_line(exc)
        return None, f"cannot read {path.name} ({first}); labels ignored, the file is left as it is"
    except ValueError as exc:
        first = str(exc).splitlines()[0]
        return None, f"cannot read {path.name} ({first}); labels ignored, the file is left as it is"


def write_labels(episode_path: Path, episode_id: str, labels: EpisodeLabels, revision: int) -> None:
    """Write the sidecar atomically (a crash leaves the old or the new labels, never half)."""
    path = labels_path(episode_path)
    temp = path.with_name(f".{path.name}.tmp")
    content = LabelsFile(episode_id=episode_id, revision=revision, labels=labels)
    temp.write_text(json.dumps(content.model_dump(mode="json"), indent=2) + "\n", encoding="utf-8")
    os.replace(temp, path)
