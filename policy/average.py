"""Weight averaging of policies fine-tuned from one start ("model soup", Wortsman et al., 2022).

Checkpoints fine-tuned from the same initialisation on overlapping data usually lie in one
basin of the loss, so the weighted mean of their weights is itself a policy, and often a better
one than each: here the mean of two DAgger iterations beat both in closed loop
(docs/research/dagger-iterations.md). The average is only defined where the
networks read their inputs the same way, so the checkpoints must agree on the architecture,
the normalisation bounds (with the compensation) and the sequence length, and, since the average
names one drive, on the drive they name; anything else is refused with the field that differs.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Sequence
from pathlib import Path

import torch

from policy.checkpoint import Checkpoint, checkpoint_hash, load_checkpoint, save_checkpoint
from policy.config import AveragedSource, utc_now
from policy.drive import DriveSettings
from policy.exceptions import CheckpointError


def _weights(count: int, weights: Sequence[float] | None) -> list[float]:
    if count < 2:
        raise CheckpointError(f"averaging needs at least 2 checkpoints, got {count}")
    if weights is None:
        return [1.0 / count] * count
    if len(weights) != count:
        raise CheckpointError(f"{len(weights)} weights for {count} checkpoints")
    if any(not 0.0 < w < math.inf for w in weights):  # also refuses NaN
        raise CheckpointError(f"weights must be positive and finite, got {list(weights)}")
    total = float(sum(weights))
    return [float(w) / total for w in weights]


def _same(checkpoints: Sequence[Checkpoint], paths: Sequence[Path]) -> None:
    first = checkpoints[0].metadata
    for other, path in zip(checkpoints[1:], paths[1:]):
        meta = other.metadata
        for field in ("model", "bounds", "sequence_steps"):
            if getattr(meta, field) != getattr(first, field):
                raise CheckpointError(f"{path} differs from {paths[0]} in its {field}; only checkpoints fine-tuned "
                                      f"from one start (same architecture and normalisation bounds) can be averaged")
        # the average names one drive: it must be each source's (one that names none drives with the defaults)
        drive, first_drive = meta.drive or DriveSettings(), first.drive or DriveSettings()
        if drive != first_drive:
            raise CheckpointError(f"{path} names another drive than {paths[0]} ({drive.model_dump()} against "
                                  f"{first_drive.model_dump()}); the average would drive as the first only")


def average_checkpoints(paths: Sequence[str | os.PathLike],
                        weights: Sequence[float] | None = None) -> Checkpoint:
    """The weighted mean of the checkpoints' weights (equal weights by default; normalised to 1).

    The metadata is the first checkpoint's, except: the training episodes are all of theirs
    (first seen first), ``data_hash`` hashes their data hashes and weights, ``train_loss`` is
    their weighted mean, ``validation_loss`` is None (nobody measured it), and
    ``averaged_from`` names every source by path, file hash and weight.

    Raises:
        CheckpointError: Fewer than 2 checkpoints, bad weights, an unreadable checkpoint, or
            checkpoints that differ in architecture, bounds, sequence length or the drive they name.
    """
    paths = [Path(p) for p in paths]
    shares = _weights(len(paths), weights)
    checkpoints = [load_checkpoint(p) for p in paths]
    _same(checkpoints, paths)
    state: dict[str, torch.Tensor] = {}
    for key, first in checkpoints[0].state_dict.items():
        tensors = [c.state_dict.get(key) for c in checkpoints]
        if any(t is None or t.shape != first.shape for t in tensors):
            raise CheckpointError(f"the checkpoints' weights differ in shape or keys at {key}")
        if first.is_floating_point():
            total = sum(w * t.to(torch.float64) for w, t in zip(shares, tensors))
            state[key] = total.to(first.dtype)
        elif all(torch.equal(first, t) for t in tensors[1:]):
            state[key] = first.clone()
        else:
            raise CheckpointError(f"the checkpoints differ in the non-float buffer {key}, which cannot be averaged")
    sources = [AveragedSource(path=str(p), sha256_16=checkpoint_hash(p), weight=w) for p, w in zip(paths, shares)]
    metas = [c.metadata for c in checkpoints]
    digest = hashlib.sha256()
    for meta, w in zip(metas, shares):
        digest.update(f"{meta.data_hash}:{w!r};".encode())
    episodes = tuple(dict.fromkeys(i for meta in metas for i in meta.train_episode_ids))
    validation = tuple(dict.fromkeys(i for meta in metas for i in meta.validation_episode_ids))
    metadata = metas[0].model_copy(update=dict(
        data_hash=digest.hexdigest(), train_episode_ids=episodes, validation_episode_ids=validation,
        train_loss=float(sum(w * m.train_loss for w, m in zip(shares, metas))), validation_loss=None,
        averaged_from=tuple(sources), created=utc_now()))
    averaged = Checkpoint(metadata=metadata, state_dict=state)
    averaged.build_model()  # the weights fit the architecture (CheckpointError if not)
    return averaged


def save_average(out: str | os.PathLike, paths: Sequence[str | os.PathLike],
                 weights: Sequence[float] | None = None) -> Checkpoint:
    """Average (see :func:`average_checkpoints`) and write the result to ``out``, which must not exist."""
    out = Path(out)
    if out.exists():
        raise CheckpointError(f"{out} exists; choose another --out (an average never overwrites a file)")
    averaged = average_checkpoints(paths, weights)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        save_checkpoint(out, averaged.build_model(), averaged.metadata)
    except OSError as exc:
        raise CheckpointError(f"--out {out}: cannot write it ({exc.strerror or exc})") from exc
    return averaged
