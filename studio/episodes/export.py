"""EIPL-style NumPy export: the arrays the paper's training code (and ours) loads."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from studio.recording.reader import EpisodeData


@dataclass(frozen=True)
class ExportResult:
    """What an export wrote.

    Attributes:
        path: The ``.npz`` file.
        episode_ids: Episodes in array order.
        steps: ``T``, the common sequence length (episodes longer than that were cut).
        longest_steps: The longest episode's steps before the cut (``steps`` when none was cut).
    """

    path: Path
    episode_ids: tuple[str, ...]
    steps: int
    longest_steps: int = 0


def export_npz(episodes: list[tuple[str, EpisodeData]], out_path: str | os.PathLike,
               steps: int | None = None) -> ExportResult:
    """Write ``images_left [N,T,H,W,3] uint8``, ``image_right0 [N,H,W,3] uint8``,
    ``joints [N,T,28] float32`` (14 angles rad then 14 torques N·m), ``ids [N]``,
    ``bed_height_cm [N]`` and ``joint_names [14]``.

    Args:
        episodes: (id, data) pairs, in the order wanted.
        out_path: The file to write (``.npz`` is appended if missing); written atomically.
        steps: Sequence length ``T``; default the shortest episode's.

    Raises:
        ValueError: No episodes, an empty episode, or ``steps`` longer than an episode.
    """
    if not episodes:
        raise ValueError("no episodes to export")
    lengths = {eid: data.steps for eid, data in episodes}
    shortest = min(lengths.values())
    if shortest == 0:
        empty = [eid for eid, n in lengths.items() if n == 0]
        raise ValueError(f"episode(s) with no steps cannot be exported: {', '.join(empty)}")
    t = shortest if steps is None else steps
    if t <= 0 or t > shortest:
        raise ValueError(f"--steps must be within 1..{shortest} (the shortest episode), got {t}")
    out = Path(out_path)
    if out.suffix != ".npz":
        out = out.with_name(out.name + ".npz")
    if out.is_dir():
        raise ValueError(f"{out} is a folder; give a file to export into (e.g. {out / 'train.npz'})")
    out.parent.mkdir(parents=True, exist_ok=True)
    arrays = {
        "images_left": np.stack([d.images_left[:t] for _, d in episodes]),
        "image_right0": np.stack([d.images_right[0] for _, d in episodes]),
        "joints": np.stack([np.concatenate([d.joint_angles_rad[:t], d.joint_torques_nm[:t]], axis=1)
                            for _, d in episodes]).astype(np.float32),
        "ids": np.asarray([eid for eid, _ in episodes]),
        "bed_height_cm": np.asarray([d.metadata.bed_height_cm for _, d in episodes], dtype=np.float32),
        "joint_names": np.asarray(episodes[0][1].metadata.joint_names),
    }
    temp = out.with_name(f".{out.name}.tmp")
    try:
        with open(temp, "wb") as f:
            np.savez(f, **arrays)
        os.replace(temp, out)
    finally:
        temp.unlink(missing_ok=True)  # a failed write leaves nothing behind
    return ExportResult(out, tuple(eid for eid, _ in episodes), t, max(lengths.values()))
