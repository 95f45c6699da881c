"""The selected library episodes read into a :class:`~policy.data.dataset.SequenceDataset`, each
relabelled rollout with its demonstration's joints, aligned, as its targets."""

from __future__ import annotations

from collections.abc import Sequence

from policy.data.compensation import CompensationScheme
from policy.data.dataset import SEQUENCE_STEPS, SequenceDataset
from policy.data.normalisation import NormalisationBounds
from policy.data.relabel import realigned, relabelled_by
from policy.exceptions import EmptySelection, MismatchedEpisodes
from studio.episodes.exceptions import EpisodeLibraryError


def load_dataset(library, summaries: Sequence, bounds: NormalisationBounds | None = None,
                 sequence_steps: int = SEQUENCE_STEPS, compensation: CompensationScheme = "paper",
                 correction_gain: float = 1.0) -> SequenceDataset:
    """Read the episodes and build a :class:`SequenceDataset` (see its errors). An episode
    tagged ``relabel:<id>`` gets that episode's joints, aligned to it, as its targets (with
    ``correction_gain``, see :func:`realigned`).

    Raises:
        MismatchedEpisodes: A relabelling episode is missing (or see the dataset's errors).
    """
    if not summaries:
        raise EmptySelection("no episodes to build a dataset from")
    episodes = [library.read(s.id) for s in summaries]
    targets = []
    for summary, episode in zip(summaries, episodes):
        target_id = relabelled_by(summary)
        if target_id is None:
            targets.append(None)
            continue
        try:
            if library.get(target_id).deleted:
                raise MismatchedEpisodes(f"episode {summary.id} is relabelled by {target_id}, which is in the trash; "
                                         f"restore it (studio episodes restore {target_id}) or remove the tag "
                                         f"relabel:{target_id}")
            target = library.read(target_id)
        except EpisodeLibraryError as exc:
            raise MismatchedEpisodes(f"episode {summary.id} is relabelled by {target_id}, which cannot be read "
                                     f"({exc}); restore it or remove the tag relabel:{target_id}") from None
        targets.append(realigned(episode, target, sequence_steps, correction_gain))
    return SequenceDataset(episodes, [s.id for s in summaries], bounds=bounds, sequence_steps=sequence_steps,
                           compensation=compensation, joint_targets=targets)
