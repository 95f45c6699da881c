"""Where the palms go: the arm's kinematics as the policy's loss needs it.

A joint-angle error matters as much as it moves a palm, and how much that is depends on the
arm's pose (at the slide under the neck 0.01 of normalised angle moves the left palm 0.82 cm
at joint 1 and 0.07 cm at joint 5). :func:`palm_sensitivity_cm` gives, per state, the
linear map from an error of the 14 normalised angle channels to the displacement of the two
palms in centimetres — each palm's site Jacobian (MuJoCo's ``mj_jacSite`` on the world's own
model) times each channel's normalisation span. The angle errors a trained policy makes
(~0.01–0.03 normalised, a degree or two) are small enough for this linearisation about the
target pose to be the palm error itself to well under a millimetre.

The robot's base is fixed, so the map does not depend on the bed or the mannequin.
"""

from __future__ import annotations

import numpy as np

import studio  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
import mujoco

from studio.sim.types import JOINT_NAMES, N_ARM_JOINTS
from studio.sim.world import arm_joint_addresses, model_path

#: Rows of the map: left palm x, y, z, then right palm x, y, z (world frame).
PALM_SITES = ("left_palm_site", "right_palm_site")
PALM_ROWS = 3 * len(PALM_SITES)
CM_PER_M = 100.0


class PalmKinematics:
    """The world's model, kept for computing palm positions and Jacobians of arm poses.

    Args:
        joint_names: The 14 angle channels' joints in their order (left j1–j7, then right).
    """

    def __init__(self, joint_names: tuple[str, ...] = JOINT_NAMES) -> None:
        m = mujoco.MjModel.from_xml_path(model_path())
        self.model, self.data = m, mujoco.MjData(m)
        self._qpos, self._dof = arm_joint_addresses(m, joint_names)
        self._sites = [m.site(s).id for s in PALM_SITES]
        self._jac = np.zeros((3, m.nv))

    def _pose(self, angles_rad: np.ndarray) -> None:
        self.data.qpos[self._qpos] = angles_rad
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def palm_positions_cm(self, angles_rad: np.ndarray) -> np.ndarray:
        """``[14]`` arm angles → ``[6]`` left then right palm position, cm (world frame)."""
        self._pose(np.asarray(angles_rad, dtype=np.float64))
        return np.concatenate([self.data.site_xpos[s] for s in self._sites]) * CM_PER_M

    def palm_jacobian_cm_per_rad(self, angles_rad: np.ndarray) -> np.ndarray:
        """``[14]`` arm angles → ``[6, 14]`` d(palm positions, cm) / d(angles, rad); the arms are
        separate chains, so a palm's rows are exactly 0 in the other arm's columns."""
        self._pose(np.asarray(angles_rad, dtype=np.float64))
        rows = []
        for s in self._sites:
            mujoco.mj_jacSite(self.model, self.data, self._jac, None, s)
            rows.append(self._jac[:, self._dof])
        return np.concatenate(rows) * CM_PER_M


def palm_sensitivity_cm(angles_rad: np.ndarray, angle_span_rad: np.ndarray,
                        kinematics: PalmKinematics | None = None) -> np.ndarray:
    """Per state, the palms' displacement (cm) per unit of each normalised angle channel.

    Args:
        angles_rad: ``[..., 14]`` arm poses (the targets the policy is trained towards).
        angle_span_rad: ``[14]`` the normalisation spans (max − min) of the angle channels:
            one normalised unit of channel i is ``span[i]`` radians.
        kinematics: A :class:`PalmKinematics` to reuse (one is made when None).

    Returns:
        ``[..., 6, 14]`` float32: left palm xyz then right palm xyz rows, angle-channel columns.
    """
    angles = np.asarray(angles_rad, dtype=np.float64)
    if angles.shape[-1] != 2 * N_ARM_JOINTS:
        raise ValueError(f"expected {2 * N_ARM_JOINTS} angles per state, got {angles.shape[-1]}")
    kinematics = kinematics or PalmKinematics()
    flat = angles.reshape(-1, angles.shape[-1])
    out = np.empty((len(flat), PALM_ROWS, flat.shape[1]), dtype=np.float32)
    span = np.asarray(angle_span_rad, dtype=np.float64)
    for i, pose in enumerate(flat):
        out[i] = kinematics.palm_jacobian_cm_per_rad(pose) * span
    return out.reshape(*angles.shape[:-1], PALM_ROWS, angles.shape[-1])
