"""Checkpoint files: weights + :class:`~policy.config.CheckpointMetadata` (config,
normalisation bounds, data hash, software version), and for resuming the optimiser and
random states. Written atomically; read with ``torch.load(weights_only=True)`` (no pickled code).
Also what a checkpoint says about how it is driven (:func:`checkpoint_drive`, :func:`check_drivable`).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError

from policy.config import CHECKPOINT_FORMAT, CheckpointMetadata
from policy.drive import DriveSettings
from policy.exceptions import CheckpointError, DisagreeingDrives
from policy.model.sarnn import SARNN


@dataclass
class Checkpoint:
    """A checkpoint read back.

    Attributes:
        metadata: What it says about itself.
        state_dict: The network's weights.
        resume: Optimiser and random states (only in a run's ``last.pt``).
    """

    metadata: CheckpointMetadata
    state_dict: dict[str, torch.Tensor]
    resume: dict[str, Any] = field(default_factory=dict)

    def build_model(self) -> SARNN:
        """The network with these weights, in eval mode."""
        model = SARNN(self.metadata.model)
        try:
            model.load_state_dict(self.state_dict)
        except RuntimeError as exc:
            raise CheckpointError(f"weights do not fit a {self.metadata.model.kind} model: "
                                  f"{str(exc).splitlines()[0]}") from exc
        return model.eval()


def save_checkpoint(path: str | os.PathLike, model: SARNN, metadata: CheckpointMetadata,
                    resume: dict[str, Any] | None = None) -> Path:
    """Write the checkpoint to ``path`` atomically (a crash leaves the previous file)."""
    path = Path(path)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "metadata_json": metadata.model_dump_json(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "resume": resume or {},
    }
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """Read a checkpoint the studio wrote.

    Raises:
        CheckpointError: Missing, unreadable, or not a studio policy checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else ''})") from exc
    found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
    if isinstance(found, str) and found.startswith("studio-policy/") and found != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} was written by another studio version (format {found!r}, this one reads "
                              f"{CHECKPOINT_FORMAT!r}); train it again with studio train")
    if not isinstance(payload, dict) or found != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a studio policy checkpoint (format {found!r}, "
                              f"expected {CHECKPOINT_FORMAT!r})")
    try:
        metadata = CheckpointMetadata.model_validate_json(payload["metadata_json"])
    except (KeyError, ValidationError) as exc:
        raise CheckpointError(f"{path}: its metadata is invalid ({str(exc).splitlines()[0]})") from exc
    return Checkpoint(metadata=metadata, state_dict=payload["state_dict"], resume=payload.get("resume") or {})


def checkpoint_hash(path: str | os.PathLike) -> str:
    """First 16 hex digits of the checkpoint file's SHA-256 (rollouts and averaged checkpoints name their sources by it)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


def checkpoint_drive(checkpoints: Iterable[str | os.PathLike], given: Mapping[str, Any] | None = None) -> DriveSettings:
    """The drive: each setting ``given`` (field → value), and for the others what the checkpoints'
    metadata name (their ``drive``; the defaults where they name none). Several checkpoints (an
    ensemble) must name the same for every setting not given. No checkpoint: ``given`` over the defaults.

    Raises:
        DisagreeingDrives: Checkpoints that name different values for a setting not given.
        CheckpointError: A checkpoint cannot be read.
        pydantic.ValidationError: A given value a :class:`DriveSettings` refuses.
    """
    given = dict(given or {})
    left = [name for name in DriveSettings.model_fields if name not in given]
    paths = list(checkpoints)
    if not left or not paths:
        return DriveSettings(**given)
    named = {str(path): load_checkpoint(path).metadata.drive or DriveSettings() for path in paths}
    for name in left:
        values = {str(path): getattr(drive, name) for path, drive in named.items()}
        if len(set(values.values())) > 1:
            listed = "; ".join(f"{path}: {value}" for path, value in values.items())
            raise DisagreeingDrives(f"the checkpoints name different drives ({name}: {listed})", setting=name)
    first = next(iter(named.values()))
    return DriveSettings(**{**{name: getattr(first, name) for name in left}, **given})


def check_drivable(settings: DriveSettings, checkpoints: Iterable[str | os.PathLike]) -> None:
    """Refuse, before anything runs, settings a checkpoint cannot be driven with.

    Raises:
        ValueError: temporal ensembling asked of a policy that predicts one step.
        CheckpointError: A checkpoint cannot be read.
    """
    if settings.temporal_ensemble is None:
        return
    for path in checkpoints:
        horizon = load_checkpoint(path).metadata.model.joint_horizon
        if horizon < 2:
            raise ValueError(f"--temporal-ensemble: {path} predicts one step (joint_horizon 1); it needs a "
                             "multi-step joint head (studio train --joint-horizon H, H > 1)")


def checkpoint_summary(path: str | os.PathLike) -> dict[str, Any]:
    """What a checkpoint was trained on, JSON-able (the studio's policies list shows it): model kind,
    episode count, data hash, epochs, best validation loss and what it was measured on, drive.

    Raises:
        CheckpointError: The file is not a readable checkpoint.
    """
    meta = load_checkpoint(path).metadata
    return {"model": meta.model.kind,
            "episodes": len(meta.train_episode_ids) + len(meta.validation_episode_ids),
            "data_hash": meta.data_hash[:12], "epochs": meta.epoch,
            "best_validation_loss": meta.validation_loss, "validation_source": meta.validation_source,
            "drive": meta.drive.model_dump(mode="json") if meta.drive else None}
