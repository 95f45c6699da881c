"""The training dataset: episodes → compensated, normalised, equal-length sequences held in memory.

Sequences of 260 steps (longer episodes are cut, shorter ones are an error); the **initial
right image** I_r(0) is kept per episode; a :class:`Batch` is the inputs and next-step targets
of a few sequences, augmented (:mod:`policy.data.augmentation`) on the inputs only.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol, get_args

import numpy as np
import torch

from policy.data.augmentation import Augmenter
from policy.data.compensation import CompensationScheme, compensate_angles, compensation_coefficients_rad_per_nm
from policy.data.normalisation import NormalisationBounds, images_to_tensor
from policy.exceptions import EmptySelection, MismatchedEpisodes
from policy.model.config import ModelKind
from studio.sim.types import JOINT_NAMES, N_JOINTS

SEQUENCE_STEPS = 260
# Smallest step unit of a normalised J channel (0.1 % of its range per step): a joint that
# hardly moves must not make its tiny errors count a thousandfold.
MIN_STEP_SCALE = 1e-3
#: What training imitates (``TrainConfig.imitate``): every step, or only the steps an operator
#: drove (HG-DAgger): a step whose recorded driver is a policy (:data:`POLICY_DRIVERS`) is not.
Imitate = Literal["all", "operator"]
#: The drivers (``EpisodeData.drivers``) that are a policy: a policy's command names its kind.
POLICY_DRIVERS = frozenset(get_args(ModelKind))


class EpisodeLike(Protocol):
    """What the dataset needs from an episode: :class:`studio.recording.EpisodeData` has it."""

    images_left: np.ndarray
    images_right: np.ndarray
    joint_angles_rad: np.ndarray
    joint_torques_nm: np.ndarray
    metadata: object
    # optional: ``drivers`` ([T] who drove each step); an episode without it counts as operator-driven


@dataclass
class Batch:
    """Model inputs (steps 0..T-2) and targets (steps 1..T-1) of ``B`` sequences.

    Attributes:
        images_left: ``[B, T-1, 3, H, W]`` inputs, augmented if asked.
        image_right0: ``[B, 3, H, W]`` I_r(0), augmented like the left images.
        joints: ``[B, T-1, 28]`` normalised J inputs.
        next_images: ``[B, T-1, 3, H, W]`` clean targets (float32).
        next_joints: ``[B, T-1, 28]`` clean targets.
        prior_joints: ``[B, T-1, 28]`` what a change head adds its step to: J without the
            per-step input noise (see :meth:`Augmenter.joints_and_prior`).
        next_palm_sensitivity: ``[B, T-1, 6, 14]`` the targets' palm sensitivity, once the
            dataset computed it (:meth:`SequenceDataset.compute_palm_sensitivity`), else None.
        placement_cm: ``[B, 3]`` where each sequence's mannequin lay (dx cm, dy cm, dyaw °).
        next_imitated: ``[B, T-1]`` bool: the target step was not driven by a policy
            (:attr:`SequenceDataset.imitated` of steps 1..T-1).
    """

    images_left: torch.Tensor
    image_right0: torch.Tensor
    joints: torch.Tensor
    next_images: torch.Tensor
    next_joints: torch.Tensor
    prior_joints: torch.Tensor | None = None
    next_palm_sensitivity: torch.Tensor | None = None
    placement_cm: torch.Tensor | None = None
    next_imitated: torch.Tensor | None = None

    def rows(self, indices: list[int]) -> "Batch":
        """The same batch with only the sequences at ``indices`` (a data-parallel process's share)."""
        return Batch(**{name: None if value is None else value[indices] for name, value in vars(self).items()})

    def to(self, device: torch.device) -> "Batch":
        """The same batch on ``device`` (itself where it is there already)."""
        if self.joints.device == device:
            return self
        return Batch(**{name: None if value is None else value.to(device, non_blocking=True)
                        for name, value in vars(self).items()})


class SequenceDataset:
    """Episodes as equal-length, normalised sequences held in memory (images as uint8).

    Args:
        episodes: Episodes (e.g. from :func:`studio.recording.read_episode`).
        episode_ids: Their ids, for messages and the checkpoint.
        bounds: Normalisation bounds to use (the training set's for validation); fitted
            on these episodes when None.
        sequence_steps: Steps per sequence (260).
        joint_targets: Per episode, None (its next J is its own next reading, as in a
            demonstration) or an episode whose J is the target instead: a policy rollout
            relabelled by the demonstrator that did the same scene (DAgger, Ross et al. 2011)
            learns "from where I am, go where the demonstrator was" rather than "continue
            my own motion". Only the joints are relabelled; the next image stays the
            rollout's own. With a multi-step head the target for J(t+h) is the relabel of
            the rollout's own state t+h−1 (the target sequence read h steps on), not the
            demonstrator's continuation from state t: the corrections the rollout went on
            to need.

    Who drove each step (an episode's ``drivers``) gives :attr:`imitated`, the steps an
    ``imitate="operator"`` run learns from (HG-DAgger).

    Raises:
        EmptySelection: No episodes.
        MismatchedEpisodes: An episode (or target) is shorter than ``sequence_steps``, or its
            image size or joints differ from the first one's (or from ``bounds``).
    """

    def __init__(self, episodes: Sequence[EpisodeLike], episode_ids: Sequence[str] | None = None,
                 bounds: NormalisationBounds | None = None, sequence_steps: int = SEQUENCE_STEPS,
                 compensation: CompensationScheme = "paper",
                 joint_targets: Sequence[EpisodeLike | None] | None = None) -> None:
        if not episodes:
            raise EmptySelection("no episodes to build a dataset from")
        if sequence_steps < 2:
            raise ValueError(f"a sequence needs at least 2 steps, got {sequence_steps}")
        ids = list(episode_ids) if episode_ids is not None else [
            str(getattr(e.metadata, "episode_id", f"#{i}")) for i, e in enumerate(episodes)]
        if len(ids) != len(episodes):
            raise ValueError(f"{len(ids)} ids for {len(episodes)} episodes")
        self.episode_ids = ids
        self.sequence_steps = sequence_steps
        self._check(episodes, bounds)
        targets = list(joint_targets) if joint_targets is not None else [None] * len(episodes)
        if len(targets) != len(episodes):
            raise ValueError(f"{len(targets)} joint targets for {len(episodes)} episodes")
        relabelled = [(f"{i} (target)", e) for i, e in zip(ids, targets) if e is not None]
        if relabelled:
            self._check([e for _, e in relabelled], bounds, [i for i, _ in relabelled])
        t = sequence_steps

        def stacked(name: str, source: Sequence[EpisodeLike]) -> np.ndarray:
            return np.stack([np.asarray(getattr(e, name)[:t], dtype=np.float64) for e in source])

        angles, torques = stacked("joint_angles_rad", episodes), stacked("joint_torques_nm", episodes)
        labels = [own if target is None else target for target, own in zip(targets, episodes)]
        target_angles, target_torques = stacked("joint_angles_rad", labels), stacked("joint_torques_nm", labels)
        if bounds is None:
            c = compensation_coefficients_rad_per_nm(compensation)
            both_angles, both_torques = np.concatenate([angles, target_angles]), np.concatenate([torques, target_torques])
            bounds = NormalisationBounds.fit(compensate_angles(both_angles, both_torques, c), both_torques, c)
        self.bounds = bounds
        self.joints = torch.from_numpy(bounds.normalise(angles, torques))
        #: ``[N, T, 28]`` what J(t+1) should be: the episode's own J, or its relabelling's
        self.target_joints = (torch.from_numpy(bounds.normalise(target_angles, target_torques)) if relabelled
                              else self.joints)
        self.relabelled = len(relabelled)
        self.images_left = torch.from_numpy(np.stack([np.asarray(e.images_left[:t], dtype=np.uint8) for e in episodes]))
        self.images_right0 = torch.from_numpy(np.stack([np.asarray(e.images_right[0], dtype=np.uint8) for e in episodes]))
        hashed = [self.images_left.numpy(), self.images_right0.numpy(), angles, torques]
        if relabelled:  # a set of demonstrations alone hashes as it always has
            hashed += [target_angles, target_torques]
        self.data_hash = _hash(*hashed)
        #: ``[N, 3]`` the mannequin's displacement in each episode (dx cm, dy cm, dyaw °) from its
        #: metadata (0 for an episode without), for the placement term (``--placement-loss``)
        self.placement_cm = torch.tensor([_placement_cm(e.metadata) for e in episodes], dtype=torch.float32)
        #: ``[N, T, 6, 14]`` per target state, the palms' displacement (cm) per normalised unit
        #: of each angle channel; None until :meth:`compute_palm_sensitivity`.
        self.palm_sensitivity: torch.Tensor | None = None
        #: ``[N, T]`` bool: the step was not driven by a policy (its recorded driver is not a policy
        #: kind; an episode without drivers counts as operator-driven). Every step of a relabelled
        #: rollout is: its targets are the demonstrator's, not the policy's.
        self.imitated = torch.from_numpy(np.stack([
            np.ones(t, dtype=bool) if target is not None else _not_policy_driven(e, t, i)
            for i, e, target in zip(ids, episodes, targets)]))

    def compute_palm_sensitivity(self) -> torch.Tensor:
        """Compute (once) and keep :attr:`palm_sensitivity` of the target joints (the palm
        loss term's map; ~20 µs a state). Linearised about the target's measured pose (the
        compensated angle less c × torque: under the lift's load the two differ by degrees),
        where the palm is."""
        if self.palm_sensitivity is None:
            from policy.kinematics import palm_sensitivity_cm

            compensated, torques = self.bounds.denormalise(self.target_joints)
            measured = compensated - np.array(self.bounds.compensation_rad_per_nm) * torques
            span = np.array(self.bounds.angle_max_rad) - np.array(self.bounds.angle_min_rad)
            self.palm_sensitivity = torch.from_numpy(palm_sensitivity_cm(measured, span))
        return self.palm_sensitivity

    def step_scale(self, floor: float = MIN_STEP_SCALE) -> torch.Tensor:
        """``[28]`` RMS of one step's change of each normalised J channel over these sequences
        (at least ``floor``): the unit a change-predicting joint head works in."""
        steps = self.target_joints[:, 1:] - self.joints[:, :-1]
        rms = steps.pow(2).mean(dim=(0, 1)).sqrt()
        return rms.clamp(min=floor)

    def _check(self, episodes: Sequence[EpisodeLike], bounds: NormalisationBounds | None,
               episode_ids: Sequence[str] | None = None) -> None:
        first_shape = None
        expected_names = tuple(bounds.joint_names) if bounds is not None else None
        for episode_id, e in zip(episode_ids or self.episode_ids, episodes):
            steps = len(e.joint_angles_rad)
            lengths = {len(e.images_left), len(e.images_right), len(e.joint_torques_nm), steps}
            if len(lengths) != 1:
                raise MismatchedEpisodes(f"episode {episode_id}: its arrays have different lengths {sorted(lengths)}")
            if steps < self.sequence_steps:
                raise MismatchedEpisodes(f"episode {episode_id} has {steps} steps; sequences need "
                                         f"{self.sequence_steps} (record full episodes or pass a shorter length)")
            shape = tuple(np.shape(e.images_left)[1:])
            if len(shape) != 3 or shape[2] != 3 or shape[0] != shape[1]:
                raise MismatchedEpisodes(f"episode {episode_id}: expected square RGB images, got shape {shape}")
            if first_shape is None:
                first_shape = shape
            elif shape != first_shape or tuple(np.shape(e.images_right)[1:]) != first_shape:
                raise MismatchedEpisodes(f"episode {episode_id}: images are {shape[0]}x{shape[1]}, "
                                         f"the first episode's are {first_shape[0]}x{first_shape[1]}")
            joints = np.shape(e.joint_angles_rad)[1:]
            if joints != (N_JOINTS,) or np.shape(e.joint_torques_nm)[1:] != (N_JOINTS,):
                raise MismatchedEpisodes(f"episode {episode_id}: expected {N_JOINTS} joint angles and torques per "
                                         f"step, got {joints} and {np.shape(e.joint_torques_nm)[1:]}")
            names = tuple(getattr(e.metadata, "joint_names", JOINT_NAMES))
            if expected_names is None:
                expected_names = names
            elif names != expected_names:
                raise MismatchedEpisodes(f"episode {episode_id}: joints {names[:2]}... differ from "
                                         f"{expected_names[:2]}... of the others")

    def __len__(self) -> int:
        return len(self.episode_ids)

    @property
    def image_size_px(self) -> int:
        return int(self.images_left.shape[2])

    def batch(self, indices: Sequence[int], augmenter: Augmenter | None = None,
              input_dtype: torch.dtype = torch.float32) -> Batch:
        """Inputs and targets of the sequences at ``indices``.

        Args:
            indices: Which sequences.
            augmenter: Applied to the inputs only (None: clean inputs).
            input_dtype: dtype of the image inputs (bfloat16 when the convs run in it).
        """
        idx = torch.as_tensor(list(indices), dtype=torch.long)
        raw_left = self.images_left[idx]  # [B, T, H, W, 3] uint8
        raw_right = self.images_right0[idx][:, None]  # [B, 1, H, W, 3]
        images = images_to_tensor(raw_left)  # [B, T, 3, H, W] clean, for the targets
        joints = self.joints[idx]
        next_joints = self.target_joints[idx][:, 1:]
        if augmenter is not None:
            both = augmenter.images_from_uint8(torch.cat([raw_left[:, :-1], raw_right], dim=1))
            inputs, inputs_right = both[:, :-1], both[:, -1]
            input_joints, prior_joints = augmenter.joints_and_prior(joints[:, :-1])
        else:
            inputs, inputs_right, input_joints = images[:, :-1], images_to_tensor(raw_right[:, 0]), joints[:, :-1]
            prior_joints = input_joints
        palm = self.palm_sensitivity[idx][:, 1:] if self.palm_sensitivity is not None else None
        return Batch(images_left=inputs.to(input_dtype), image_right0=inputs_right.to(input_dtype),
                     joints=input_joints.contiguous(), next_images=images[:, 1:], next_joints=next_joints.contiguous(),
                     prior_joints=prior_joints.contiguous(), next_palm_sensitivity=palm,
                     placement_cm=self.placement_cm[idx], next_imitated=self.imitated[idx][:, 1:])


def _not_policy_driven(episode: EpisodeLike, steps: int, episode_id: str) -> np.ndarray:
    """``[steps]`` bool: the step's recorded driver is not a policy (all True without drivers)."""
    drivers = getattr(episode, "drivers", None)
    if drivers is None:
        return np.ones(steps, dtype=bool)
    drivers = list(drivers)[:steps]
    if len(drivers) != steps:
        raise MismatchedEpisodes(f"episode {episode_id}: {len(drivers)} drivers for {steps} steps")
    return np.array([d not in POLICY_DRIVERS for d in drivers], dtype=bool)


def _placement_cm(metadata) -> tuple[float, float, float]:
    """An episode's mannequin displacement as (dx cm, dy cm, dyaw °); zeros without metadata."""
    return (100.0 * float(getattr(metadata, "placement_dx_m", 0.0)),
            100.0 * float(getattr(metadata, "placement_dy_m", 0.0)),
            math.degrees(float(getattr(metadata, "placement_dyaw_rad", 0.0))))


def _hash(*arrays: np.ndarray) -> str:
    digest = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        digest.update(f"{a.dtype}{a.shape}".encode())
        digest.update(a.data)
    return digest.hexdigest()
