"""Relabelled rollouts (``studio dagger``): an episode tagged ``relabel:<id>`` keeps its own
images and J as inputs; its J targets are episode ``<id>``'s, aligned to it along the path
(:func:`aligned_target_steps`), not by time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policy.data.dataset import EpisodeLike


#: tag of an episode whose joints relabel another one (``relabel:<its id>`` on that one); it
#: is not trained on as a demonstration unless named by id
RELABEL_ONLY_TAG = "relabel-only"
RELABEL_TAG_PREFIX = "relabel:"
#: how far (steps) the demonstrator's path is searched for the state nearest a rollout's
RELABEL_WINDOW_STEPS = 30


def relabelled_by(summary) -> str | None:
    """The id of the episode whose joints relabel this one (its ``relabel:<id>`` tag), if any."""
    for tag in summary.labels.tags:
        if tag.startswith(RELABEL_TAG_PREFIX):
            return tag[len(RELABEL_TAG_PREFIX):]
    return None


def aligned_target_steps(angles_rad: np.ndarray, target_angles_rad: np.ndarray,
                         window_steps: int = RELABEL_WINDOW_STEPS) -> np.ndarray:
    """Re-index a relabelling demonstration along a rollout: ``[T]`` indices into the
    demonstration such that entry t+1 is the step after the demonstrated state nearest the
    rollout's state t (searched within ±``window_steps`` of t).

    A time-indexed label would ask a rollout that runs late to jump to where the demonstrator
    was at that time; this one asks for the demonstrator's next step from the nearest point of
    its path: back toward the path, at the path's pace.
    """
    return _steps_after(nearest_demonstrated_states(angles_rad, target_angles_rad, window_steps))


def _steps_after(nearest: np.ndarray) -> np.ndarray:
    """``[T]`` target indices from the nearest demonstrated states: entry t+1 is nearest[t] + 1."""
    return np.concatenate([[0], nearest + 1]).astype(np.int64)


def nearest_demonstrated_states(angles_rad: np.ndarray, target_angles_rad: np.ndarray,
                                window_steps: int = RELABEL_WINDOW_STEPS) -> np.ndarray:
    """``[T − 1]``: for each rollout state t < T − 1, the index of the demonstrated state
    nearest it in measured angles, searched within ±``window_steps`` of t among the states
    that have a next one (so ``nearest + 1`` is always a demonstrated step)."""
    steps = min(len(angles_rad), len(target_angles_rad))
    nearest = np.zeros(max(steps - 1, 0), dtype=np.int64)
    for t in range(steps - 1):
        lo, hi = max(0, t - window_steps), min(steps - 1, t + window_steps + 1)
        nearest[t] = lo + int(np.argmin(np.linalg.norm(target_angles_rad[lo:hi] - angles_rad[t], axis=1)))
    return nearest


@dataclass
class _Realigned:
    """A demonstration's joints re-indexed along a rollout (see :func:`aligned_target_steps`)."""

    images_left: np.ndarray
    images_right: np.ndarray
    joint_angles_rad: np.ndarray
    joint_torques_nm: np.ndarray
    metadata: object


def realigned(rollout: EpisodeLike, demonstration: EpisodeLike, sequence_steps: int,
              correction_gain: float = 1.0) -> EpisodeLike:
    """``demonstration`` as the joint target of ``rollout``, aligned to it over ``sequence_steps``.

    With ``correction_gain`` g ≠ 1 the target angles after state t are the demonstrator's
    next step plus (g − 1) × (its nearest state − the rollout's state t): the pull back to
    the path, g times as strong (g = 1: the demonstrator's step as it is).
    """
    if len(demonstration.joint_angles_rad) < sequence_steps:
        return demonstration  # the dataset's length check names it
    t = sequence_steps
    own, path = np.asarray(rollout.joint_angles_rad[:t]), np.asarray(demonstration.joint_angles_rad[:t])
    nearest = nearest_demonstrated_states(own, path)
    index = _steps_after(nearest)  # aligned_target_steps(own, path)
    angles = path[index]
    if correction_gain != 1.0:
        angles[1:] += (correction_gain - 1.0) * (path[nearest] - own[:-1])
    return _Realigned(images_left=demonstration.images_left[:t], images_right=demonstration.images_right[:t],
                      joint_angles_rad=angles,
                      joint_torques_nm=np.asarray(demonstration.joint_torques_nm)[index],
                      metadata=demonstration.metadata)
