"""Augmentation on the inputs only (targets stay clean): colour jitter and pixel noise on the
images, Gaussian noise and a slow drift on J, a shifted I_r(0) placement.
"""

from __future__ import annotations

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field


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
