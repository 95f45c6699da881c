"""Which library episodes to train and validate on (:class:`EpisodeSelection`, :func:`select_episodes`)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from policy.data.relabel import RELABEL_ONLY_TAG, relabelled_by
from policy.exceptions import EmptySelection

TEST_SPLIT = "test"  # studio.episodes.Split's held-out value


class EpisodeSelection(BaseModel):
    """Which library episodes to train on.

    Attributes:
        ids: Explicit episode ids (None: every live episode).
        validation_ids: Extra episodes to validate on (besides those labelled ``split=validation``).
        success_only: Only episodes labelled successful. Without it, episodes labelled
            failed are left out unless named in ``ids``.
        tags: Only episodes with all of these tags.
        source: Only episodes recorded from this source (``scripted``, ``gizmo``, ...).

    Episodes tagged ``relabel-only`` (a demonstrator's run kept to relabel a policy rollout)
    are left out unless named in ``ids``; a relabelled rollout is taken whatever its own
    success label says (it is the demonstrator's joints it teaches).

    Episodes labelled ``split=test`` are held out: never trained or validated on, even when named.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    ids: tuple[str, ...] | None = None
    validation_ids: tuple[str, ...] = ()
    success_only: bool = False
    tags: tuple[str, ...] = ()
    source: str | None = None

    def describe(self) -> str:
        parts = [f"ids {','.join(self.ids)}" if self.ids else "all live episodes"]
        if self.success_only:
            parts.append("labelled successful")
        if self.tags:
            parts.append(f"tagged {','.join(self.tags)}")
        if self.source:
            parts.append(f"source {self.source}")
        return ", ".join(parts)


def select_episodes(library, selection: EpisodeSelection) -> tuple[list, list]:
    """(training, validation) :class:`~studio.episodes.EpisodeSummary` lists from the library.

    Episodes labelled ``split=validation`` (and ``selection.validation_ids``) validate;
    the rest train, except those labelled ``split=test``: held out from both.

    Raises:
        EmptySelection: No training episode matches, or a named episode is held out for testing.
        studio.episodes.EpisodeNotFound / InvalidEpisodeRef: A named id is not in the library.
    """
    explicit = selection.ids is not None
    candidates = [library.get(i) for i in selection.ids] if explicit else library.list()
    in_trash = [s.id for s in candidates if s.deleted]
    if in_trash:
        raise EmptySelection(f"episode(s) {', '.join(in_trash)} are in the trash (studio episodes restore ID)")
    extra = [library.get(i) for i in selection.validation_ids]
    held_out = [s.id for s in (candidates if explicit else []) + extra if s.labels.split == TEST_SPLIT]
    if held_out:
        raise EmptySelection(f"episode(s) {', '.join(dict.fromkeys(held_out))} are held out for testing (split=test); "
                             "relabel them (studio episodes label ID --split unset) to train or validate on them")

    def keep(s) -> bool:
        if s.labels.split == TEST_SPLIT:
            return False
        if selection.success_only and s.labels.success is not True:
            return False
        if not explicit and (RELABEL_ONLY_TAG in s.labels.tags
                             or (s.labels.success is False and relabelled_by(s) is None)):
            return False
        if selection.tags and not set(selection.tags) <= set(s.labels.tags):
            return False
        return selection.source is None or s.source == selection.source

    chosen = [s for s in candidates if keep(s)]
    validation = [s for s in chosen if s.labels.split == "validation"] + [s for s in extra if s not in chosen]
    validation_ids = {s.id for s in validation}
    train = [s for s in chosen if s.id not in validation_ids]
    if not train:
        total = len(library.list())
        raise EmptySelection(f"no training episodes match ({selection.describe()}; {len(validation)} for validation, "
                             f"{total} live in {library.data_dir}); record some with: studio demo --episodes 9")
    return train, validation
