"""The training dataset (paper §IV-B): episodes → compensated, normalised 260-step sequences.

Processing, the same at training and at run time:

* **Compensation**: under impedance control the measured angle lags the commanded one by
  τ/K. As in the paper, the left arm's joints 1, 4 and 6 get ``angle += c × torque``. The
  paper's c = 0.001 rad/N·m is its robot's deviation per torque; ours is 1/K of our
  hard-mode gains (:func:`studio.control.impedance.compensation_rad_per_nm`):
  j1 1/440 = 0.0023, j4 1/264 = 0.0038, j6 1/52.8 = 0.019 rad/N·m. Hard mode because the
  policy runs in hard mode throughout. The torque reading is the torque the joint exerts
  against the contact, so q + τ/K is the angle the controller was commanded to hold.
* **Min-max normalisation** of angles and torques per joint to [0, 1] with bounds fitted on
  the training episodes and stored with the model (:class:`NormalisationBounds`).
* **Images** ÷ 255; the **initial right image** I_r(0) is kept per episode.
* **Sequences** of 260 steps (longer episodes are cut, shorter ones are an error).
* **Augmentation** on the inputs only (targets stay clean): colour jitter and pixel noise on
  the images, Gaussian noise on J.
* **Relabelled rollouts** (``studio dagger``): an episode tagged ``relabel:<id>`` keeps its
  own images and J as inputs; its J targets are episode ``<id>``'s, aligned to it
  (:func:`aligned_target_steps`).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

from policy.exceptions import EmptySelection, MismatchedEpisodes
from studio.episodes.exceptions import EpisodeLibraryError
from studio.sim.types import JOINT_NAMES, N_JOINTS, ImpedanceMode
from studio.control.impedance import compensation_rad_per_nm

SEQUENCE_STEPS = 260
#: Left-arm joints (1..7) whose angle is compensated by c × torque (paper §IV-B).
COMPENSATED_LEFT_JOINTS = (1, 4, 6)
# Smallest span of a normalised channel: a joint that never moved (or never felt torque) in
# the demonstrations must not turn a little run-time noise into huge inputs.
MIN_ANGLE_SPAN_RAD = 0.01
MIN_TORQUE_SPAN_NM = 0.1
# Smallest step unit of a normalised J channel (0.1 % of its range per step): a joint that
# hardly moves must not make its tiny errors count a thousandfold.
MIN_STEP_SCALE = 1e-3


CompensationScheme = Literal["paper", "all"]


def compensation_coefficients_rad_per_nm(scheme: CompensationScheme = "paper") -> np.ndarray:
    """c per joint (left j1..j7, right j1..j7), 1/K_hard where compensated, zero elsewhere.

    ``paper``: left j1, j4, j6 (paper §IV-B). ``all``: every joint of both arms, so that in
    hard mode the command q + τ/K reproduces the demonstrated torque at every joint (a
    change-predicting head then holds loads the paper's scheme leaves to sag at j2, j3, j5
    and the right arm).
    """
    c = np.zeros(N_JOINTS)
    arm = N_JOINTS // 2
    for index in range(N_JOINTS):
        joint = index % arm + 1
        if scheme == "all" or (index < arm and joint in COMPENSATED_LEFT_JOINTS):
            c[index] = compensation_rad_per_nm(joint, ImpedanceMode.HARD)
    return c


def compensate_angles(angles_rad: np.ndarray, torques_nm: np.ndarray, coefficients_rad_per_nm: np.ndarray) -> np.ndarray:
    """``angle + c × torque`` per joint (arrays ``[..., 14]``)."""
    return np.asarray(angles_rad, dtype=np.float64) + np.asarray(coefficients_rad_per_nm) * np.asarray(torques_nm)


def images_to_tensor(images: np.ndarray | torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """uint8 ``[..., H, W, 3]`` → ``[..., 3, H, W]`` in [0, 1] (÷ 255), channels-last in memory."""
    x = torch.as_tensor(images)
    return x.to(dtype).div_(255.0).movedim(-1, -3)


class NormalisationBounds(BaseModel):
    """Min-max bounds of J per joint and the compensation applied before them.

    Stored in every checkpoint so run time normalises exactly as training did.

    Attributes:
        joint_names: Order of the 14 joints.
        compensation_rad_per_nm: c per joint (zero where no compensation).
        angle_min_rad, angle_max_rad: Bounds of the compensated angles.
        torque_min_nm, torque_max_nm: Bounds of the torques.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    joint_names: tuple[str, ...] = JOINT_NAMES
    compensation_rad_per_nm: tuple[float, ...]
    angle_min_rad: tuple[float, ...]
    angle_max_rad: tuple[float, ...]
    torque_min_nm: tuple[float, ...]
    torque_max_nm: tuple[float, ...]

    @model_validator(mode="after")
    def _consistent(self) -> "NormalisationBounds":
        n = len(self.joint_names)
        for name in ("compensation_rad_per_nm", "angle_min_rad", "angle_max_rad", "torque_min_nm", "torque_max_nm"):
            values = getattr(self, name)
            if len(values) != n:
                raise ValueError(f"{name} has {len(values)} values for {n} joints")
            if not all(np.isfinite(values)):
                raise ValueError(f"{name} must be finite")
        if any(hi <= lo for lo, hi in zip(self.angle_min_rad, self.angle_max_rad)) or \
                any(hi <= lo for lo, hi in zip(self.torque_min_nm, self.torque_max_nm)):
            raise ValueError("every max bound must exceed its min bound")
        return self

    @classmethod
    def fit(cls, compensated_angles_rad: np.ndarray, torques_nm: np.ndarray, coefficients_rad_per_nm: np.ndarray,
            joint_names: Sequence[str] = JOINT_NAMES) -> "NormalisationBounds":
        """Bounds of ``[..., 14]`` arrays; spans narrower than a floor are widened about their centre."""
        angles = np.asarray(compensated_angles_rad).reshape(-1, len(joint_names))
        torques = np.asarray(torques_nm).reshape(-1, len(joint_names))
        a_lo, a_hi = _widen(angles.min(0), angles.max(0), MIN_ANGLE_SPAN_RAD)
        t_lo, t_hi = _widen(torques.min(0), torques.max(0), MIN_TORQUE_SPAN_NM)
        return cls(joint_names=tuple(joint_names), compensation_rad_per_nm=_floats(coefficients_rad_per_nm),
                   angle_min_rad=_floats(a_lo), angle_max_rad=_floats(a_hi),
                   torque_min_nm=_floats(t_lo), torque_max_nm=_floats(t_hi))

    def _arrays(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.array(self.angle_min_rad + self.torque_min_nm)
        hi = np.array(self.angle_max_rad + self.torque_max_nm)
        return lo, hi

    def normalise(self, angles_rad: np.ndarray, torques_nm: np.ndarray) -> np.ndarray:
        """Measured angles and torques ``[..., 14]`` → J ``[..., 28]`` in [0, 1] (compensation included)."""
        compensated = compensate_angles(angles_rad, torques_nm, np.array(self.compensation_rad_per_nm))
        lo, hi = self._arrays()
        joints = np.concatenate([compensated, np.asarray(torques_nm, dtype=np.float64)], axis=-1)
        return ((joints - lo) / (hi - lo)).astype(np.float32)

    def denormalise(self, joints: np.ndarray | torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """J ``[..., 28]`` → (compensated angles rad ``[..., 14]``, torques N·m ``[..., 14]``)."""
        j = joints.detach().cpu().numpy() if isinstance(joints, torch.Tensor) else np.asarray(joints)
        lo, hi = self._arrays()
        physical = j.astype(np.float64) * (hi - lo) + lo
        n = len(self.joint_names)
        return physical[..., :n], physical[..., n:]


def _widen(lo: np.ndarray, hi: np.ndarray, min_span: float) -> tuple[np.ndarray, np.ndarray]:
    centre, half = (lo + hi) / 2.0, np.maximum((hi - lo) / 2.0, min_span / 2.0)
    return centre - half, centre + half


def _floats(values: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(values).ravel())


class EpisodeLike(Protocol):
    """What the dataset needs from an episode: :class:`studio.recording.EpisodeData` has it."""

    images_left: np.ndarray
    images_right: np.ndarray
    joint_angles_rad: np.ndarray
    joint_torques_nm: np.ndarray
    metadata: object


class Augmentation(BaseModel):
    """Input-only augmentation settings, drawn anew per sequence and epoch.

    Attributes:
        brightness: Uniform shift of all pixels in ±brightness.
        contrast: Scale about mid-grey (0.5) in 1 ± contrast.
        channel_gain: Per-colour-channel gain in 1 ± channel_gain (a colour tint).
        pixel_noise_std: Gaussian noise per pixel (in [0, 1] units).
        joint_noise_std: Gaussian noise on normalised J, fresh every step.
        angle_drift_std: A slow offset on the normalised angle inputs (an Ornstein–Uhlenbeck
            process, stationary std this, drawn per sequence): the arm "is" a little off the
            demonstrated path for a second or so, as it will be in closed loop, while the
            targets stay on the path, so the model learns to steer back (DART-style noise
            injection, Laskey et al. 2017). 0 turns it off.
        angle_drift_steps: Correlation time of that offset, in steps.
        right_dx_noise_cm: Shift I_r(0)'s attention points, per sequence, as far as a mannequin
            displaced by a Gaussian this many centimetres along the body would move them (the
            direction fitted on the training episodes' recorded placements, see
            :class:`policy.train.Trainer`), while the targets keep the true placement: the one view
            the policy reads the placement from becomes unreliable along the body, so it has to
            read it from the left image it sees all the way down. 0 turns it off.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    brightness: float = Field(default=0.08, ge=0.0, le=1.0)
    contrast: float = Field(default=0.15, ge=0.0, le=1.0)
    channel_gain: float = Field(default=0.05, ge=0.0, le=1.0)
    pixel_noise_std: float = Field(default=0.02, ge=0.0, le=1.0)
    joint_noise_std: float = Field(default=0.01, ge=0.0, le=1.0)
    angle_drift_std: float = Field(default=0.0, ge=0.0, le=1.0)
    angle_drift_steps: float = Field(default=20.0, gt=0.0)
    right_dx_noise_cm: float = Field(default=0.0, ge=0.0, le=100.0, allow_inf_nan=False)

    @classmethod
    def none(cls) -> "Augmentation":
        return cls(brightness=0.0, contrast=0.0, channel_gain=0.0, pixel_noise_std=0.0, joint_noise_std=0.0,
                   angle_drift_std=0.0)


class Augmenter:
    """Applies an :class:`Augmentation` with a seeded random source.

    Pixel noise comes from a bank of pre-drawn Gaussian frames, picked at random per frame:
    drawing fresh noise for every pixel of every epoch cost more than the rest of the input
    pipeline together on the 2-core CPU.

    Args:
        settings: What to apply.
        generator: The random source (a run's, so results follow its seed).
    """

    NOISE_BANK_FRAMES = 512

    def __init__(self, settings: Augmentation, generator: torch.Generator) -> None:
        self.settings = settings
        self.generator = generator
        self._bank: torch.Tensor | None = None

    def _noise(self, frames: int, shape: tuple[int, ...]) -> torch.Tensor:
        if self._bank is None or tuple(self._bank.shape[1:]) != shape:
            self._bank = torch.randn((self.NOISE_BANK_FRAMES, *shape), generator=self.generator)
        pick = torch.randint(0, self.NOISE_BANK_FRAMES, (frames,), generator=self.generator)
        return self._bank[pick]

    def images_from_uint8(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 ``[B, T, H, W, 3]`` → augmented float ``[B, T, 3, H, W]`` in [0, 1] (one colour
        transform per sequence), computed as one affine map of the raw pixels plus noise."""
        s, g = self.settings, self.generator
        b = images.shape[0]

        def uniform(shape: tuple[int, ...], half_width: float) -> torch.Tensor:
            return half_width * (2.0 * torch.rand(shape, generator=g) - 1.0)

        scale = 1.0 + uniform((b, 1, 1), s.contrast)  # [B, 1, 1] broadcasts over T and channels
        gain = 1.0 + uniform((b, 1, 3), s.channel_gain)
        shift = uniform((b, 1, 1), s.brightness)
        slope = (scale * gain / 255.0)[:, :, None, None, :]  # [B, 1, 1, 1, 3] over [B, T, H, W, 3]
        offset = ((0.5 * (1.0 - scale)) * gain + shift)[:, :, None, None, :]
        out = torch.addcmul(offset, images.to(torch.float32), slope)  # [B, T, H, W, 3]
        out = out.movedim(-1, -3)  # [B, T, 3, H, W], still stored channels-last
        if s.pixel_noise_std:
            frames = out.shape[0] * out.shape[1]
            noise = self._noise(frames, tuple(out.shape[2:]))
            out = out.add_(noise.reshape(out.shape), alpha=s.pixel_noise_std)
        return out.clamp_(0.0, 1.0)

    def joints(self, joints: torch.Tensor) -> torch.Tensor:
        """Normalised J ``[B, T, 28]`` (angles then torques) as the network sees it: with
        angle drift and per-step noise."""
        return self.joints_and_prior(joints)[0]

    def joints_and_prior(self, joints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(network input, prior) for clean J ``[B, T, 28]``.

        The drift moves both: the robot really is off the path, and the head must learn the
        way back. The per-step noise is on the network input only: it stands for sensor
        noise the features must shrug off, not for a place the arm is at, so the step is
        still added to the clean reading.
        """
        s = self.settings
        prior = joints
        if s.angle_drift_std:
            n = joints.shape[-1] // 2
            drift = self._drift(joints.shape[:-1] + (n,))
            prior = torch.cat([joints[..., :n] + drift, joints[..., n:]], dim=-1)
        inputs = prior
        if s.joint_noise_std:
            inputs = prior + s.joint_noise_std * torch.randn(joints.shape, generator=self.generator)
        return inputs, prior

    def _drift(self, shape: tuple[int, ...]) -> torch.Tensor:
        """An Ornstein–Uhlenbeck process ``[B, T, n]`` along T with stationary std ``angle_drift_std``."""
        s = self.settings
        b, t, n = shape
        a = float(np.exp(-1.0 / s.angle_drift_steps))
        kicks = torch.randn((b, t, n), generator=self.generator) * (s.angle_drift_std * np.sqrt(1.0 - a * a))
        kicks[:, 0] = torch.randn((b, n), generator=self.generator) * s.angle_drift_std  # start stationary
        # x_t = a·x_{t-1} + kick_t, as a sum of kicks weighted by a^(t-k): one matmul, no Python loop
        steps = torch.arange(t, dtype=torch.float32)
        lag = steps[:, None] - steps[None, :]
        weights = torch.where(lag >= 0, a ** lag.clamp(min=0), torch.zeros(()))  # [T, T]
        return torch.einsum("ts,bsn->btn", weights, kicks)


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
    """

    images_left: torch.Tensor
    image_right0: torch.Tensor
    joints: torch.Tensor
    next_images: torch.Tensor
    next_joints: torch.Tensor
    prior_joints: torch.Tensor | None = None
    next_palm_sensitivity: torch.Tensor | None = None
    placement_cm: torch.Tensor | None = None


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
                     placement_cm=self.placement_cm[idx])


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
    the rest train.

    Raises:
        EmptySelection: No training episode matches.
        studio.episodes.EpisodeNotFound / InvalidEpisodeRef: A named id is not in the library.
    """
    explicit = selection.ids is not None
    candidates = [library.get(i) for i in selection.ids] if explicit else library.list()
    in_trash = [s.id for s in candidates if s.deleted]
    if in_trash:
        raise EmptySelection(f"episode(s) {', '.join(in_trash)} are in the trash (studio episodes restore ID)")

    def keep(s) -> bool:
        if selection.success_only and s.labels.success is not True:
            return False
        if not explicit and (RELABEL_ONLY_TAG in s.labels.tags
                             or (s.labels.success is False and relabelled_by(s) is None)):
            return False
        if selection.tags and not set(selection.tags) <= set(s.labels.tags):
            return False
        return selection.source is None or s.source == selection.source

    chosen = [s for s in candidates if keep(s)]
    extra = [library.get(i) for i in selection.validation_ids]
    validation = [s for s in chosen if s.labels.split == "validation"] + [s for s in extra if s not in chosen]
    validation_ids = {s.id for s in validation}
    train = [s for s in chosen if s.id not in validation_ids]
    if not train:
        total = len(library.list())
        raise EmptySelection(f"no training episodes match ({selection.describe()}; {len(validation)} for validation, "
                             f"{total} live in {library.data_dir}); record some with: studio demo --episodes 9")
    return train, validation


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
