"""The types that cross the world's one stepping API.

A :class:`Command` is what every source (gizmo, pose stream, scripted demonstrator, learned
policy) produces; an :class:`Observation` is what the world gives back every control step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from pydantic import BaseModel, ConfigDict, field_validator

N_ARM_JOINTS = 7
N_JOINTS = 2 * N_ARM_JOINTS  # left j1..j7 then right j1..j7

ARM_SIDES = ("left", "right")
JOINT_NAMES: tuple[str, ...] = tuple(f"{side}_j{i}" for side in ARM_SIDES for i in range(1, N_ARM_JOINTS + 1))


class ImpedanceMode(str, Enum):
    """Joint impedance: soft for reaching (1 cm per 3 N at the hand), hard for lifting (1 cm per 8 N)."""

    SOFT = "soft"
    HARD = "hard"


class Command(BaseModel):
    """One command: 14 target joint angles (left j1..j7, right j1..j7) and an impedance mode.

    Attributes:
        joint_targets_rad: Target angle per arm joint, radians.
        impedance_mode: Which impedance gains the controller uses.
        source: Which source produced it (``gizmo``, ``pose_stream``, ``scripted``, ``policy``...).
    """

    model_config = ConfigDict(frozen=True)

    joint_targets_rad: tuple[float, ...]
    impedance_mode: ImpedanceMode = ImpedanceMode.SOFT
    source: str = "unknown"

    @field_validator("joint_targets_rad")
    @classmethod
    def _fourteen_finite(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        if len(value) != N_JOINTS:
            raise ValueError(f"expected {N_JOINTS} joint targets (left j1..j7, right j1..j7), got {len(value)}")
        bad = [i for i, v in enumerate(value) if not math.isfinite(v)]
        if bad:
            raise ValueError(f"joint targets must be finite; non-finite at indices {bad}")
        return value

    @classmethod
    def from_array(cls, q_rad: np.ndarray, mode: ImpedanceMode | str, source: str) -> "Command":
        return cls(joint_targets_rad=tuple(float(v) for v in np.asarray(q_rad).ravel()),
                   impedance_mode=ImpedanceMode(mode), source=source)

    def as_array(self) -> np.ndarray:
        return np.asarray(self.joint_targets_rad, dtype=np.float64)


@dataclass(frozen=True)
class ContactReading:
    """A robot part touching something: ``robot_part`` (e.g. ``left_hand``) and ``other_part``
    (``head``, ``neck``, ``back``, ``arm``, ``pelvis``, ``knee``, ``thigh``, ``shin``, ``foot``,
    ``bed``, ``rail``) with the summed normal force in newtons."""

    robot_part: str
    other_part: str
    force_n: float


@dataclass(frozen=True)
class Observation:
    """What the robot senses at one control step (20 Hz).

    Joint arrays are ordered left j1..j7 then right j1..j7. ``joint_torques_nm`` is the
    external-load reading of a joint torque sensor: the torque each joint exerts against
    contacts and limits (≈ 0 in free motion), averaged over the control step.
    """

    step: int
    time_s: float
    joint_angles_rad: np.ndarray
    joint_velocities_rad_s: np.ndarray
    joint_torques_nm: np.ndarray
    commanded_angles_rad: np.ndarray
    impedance_mode: ImpedanceMode
    left_image: np.ndarray | None  # (H, W, 3) uint8
    right_image: np.ndarray | None
    contacts: tuple[ContactReading, ...] = field(default_factory=tuple)

    def touches(self, robot_part: str, other_part: str) -> bool:
        return any(c.robot_part == robot_part and c.other_part == other_part for c in self.contacts)


@dataclass(frozen=True)
class WorldTruth:
    """Ground truth the robot cannot sense; for the scripted demonstrator, the success checker
    and plots only (a learned policy never sees it)."""

    bed_height_m: float
    neck_pos_m: np.ndarray  # centre of the neck capsule, world frame
    head_pos_m: np.ndarray
    knee_near_pos_m: np.ndarray  # knee of the leg nearer the robot
    hip_pos_m: np.ndarray  # torso hinge
    torso_pitch_rad: float  # 0 = supine, + = upper body raised
    mannequin_shift_m: float  # planar distance the pelvis has moved since reset
    left_palm_pos_m: np.ndarray
    right_palm_pos_m: np.ndarray


@dataclass(frozen=True)
class MannequinPoses:
    """World-frame poses of the mannequin's bodies at one instant (copies, safe to keep).

    Attributes:
        bodies: Body names, in model order (``mannequin_pelvis``, ``mannequin_torso``...).
        positions_m: [B, 3] body origins, metres.
        wxyz: [B, 4] body orientations, unit quaternions (w, x, y, z).
    """

    bodies: tuple[str, ...]
    positions_m: np.ndarray
    wxyz: np.ndarray
