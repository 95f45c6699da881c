"""Normalisation, the same at training and at run time: min-max bounds of J per joint, stored
with the model (:class:`NormalisationBounds`), and images ÷ 255 (:func:`images_to_tensor`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, model_validator

from policy.data.compensation import compensate_angles
from studio.sim.types import JOINT_NAMES

# Smallest span of a normalised channel: a joint that never moved (or never felt torque) in
# the demonstrations must not turn a little run-time noise into huge inputs.
MIN_ANGLE_SPAN_RAD = 0.01
MIN_TORQUE_SPAN_NM = 0.1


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
