"""Synthetic index rows for benchmarks and tests: a library of 10 000 episodes from a few real files.

:func:`fill_index` adds rows to the index only. Each row names one of a few real, recorded
episode files as its ``file`` (so opening or reading a synthetic episode reads that file) and
draws its own id, time, source, bed height, status and labels. The rows are for reading:

* the library's next :meth:`~studio.episodes.EpisodeLibrary.refresh` (a recording closing, a
  delete, a restore, opening the folder again, ``reindex``) drops them, since no file of their
  own backs them;
* labelling, deleting or restoring one would act on the shared file and its sidecar: don't.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from datetime import datetime, timedelta, timezone

from studio.episodes.index import EpisodeIndex
from studio.episodes.labels import EpisodeLabels
from studio.episodes.library import EpisodeLibrary
from studio.episodes.models import EpisodeSummary

SYNTHETIC_PREFIX = "synthetic-"
SOURCES = ("scripted", "gizmo", "policy", "bvh", "keyboard")
TAGS = ("clean", "night", "slip", "rollout", "relabel-only", "dagger:3", "v1.2", "hard_mode")
NOTES = ("", "", "", "hand slipped once", "Good lift", "mannequin rotated 10% more", "re-grasp at step 120",
         "left_wrist torque high", "operator: A. Tanaka", "CHECK the bed height")
_START = datetime(2025, 1, 1, tzinfo=timezone.utc)


def fill_index(target: EpisodeLibrary | EpisodeIndex, n: int, templates: Sequence[EpisodeSummary] | None = None,
               *, seed: int = 0) -> list[str]:
    """Add ``n`` synthetic rows to a library's index (one transaction); returns their ids.

    Args:
        target: The library (or its index) to fill.
        n: How many rows.
        templates: Real indexed episodes whose files the rows reference, in turn (default: every
            live episode of the index). Steps, duration, size and status come from the template.
        seed: Draws the rows' values; the same seed gives the same rows.

    Ids are ``synthetic-00000``, ``synthetic-00001``, ...; about 5 % are in the trash, and the
    labels cover every success, split, a few tags and notes with ``%`` and ``_`` in them.

    Raises:
        ValueError: No template (record a few real episodes first, e.g. ``studio demo``).
    """
    index = target._index if isinstance(target, EpisodeLibrary) else target
    templates = list(templates) if templates is not None else index.all(deleted=False)
    if not templates:
        raise ValueError("no episode to reference: record a few real ones first (studio demo --episodes 3)")
    stats = index.file_stats()
    rng = random.Random(seed)
    rows = []
    for k in range(n):
        template = templates[k % len(templates)]
        mtime_ns = stats.get(template.id, (template.file, template.size_bytes, 0))[2]
        tags = tuple(rng.sample(TAGS, rng.choice((0, 0, 1, 1, 2, 3))))
        labels = EpisodeLabels(success=rng.choice((None, True, True, False)),
                               split=rng.choice((None, None, "train", "validation", "test")),
                               tags=tags, notes=rng.choice(NOTES))
        rows.append((template.model_copy(update={
            "id": f"{SYNTHETIC_PREFIX}{k:05d}",
            "created": _START + timedelta(seconds=37 * k + rng.random()),
            "source": rng.choice(SOURCES),
            "bed_height_cm": float(rng.randint(54, 73)),
            "seed": k,
            "deleted": rng.random() < 0.05,
            "labels": labels,
            "labels_revision": rng.choice((0, 0, 1, 2, 5)) if labels != EpisodeLabels() else 0,
        }), mtime_ns))
    index.upsert_many(rows)
    return [summary.id for summary, _ in rows]
