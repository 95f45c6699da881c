"""Differential inverse kinematics for one 7-DOF arm (damped least squares, posture null space).

Runs on a private MjData (kinematics only), so it never touches the live simulation.
Used by the gizmo source and the scripted demonstrator to turn a palm pose into 7 joint
targets within the joint limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import studio  # noqa: F401
import mujoco

from studio.sim.types import N_ARM_JOINTS


@dataclass
class IKResult:
    joint_angles_rad: np.ndarray  # 7
    position_error_m: float
    orientation_error_rad: float
    converged: bool


class ArmIK:
    """Solve palm-site pose targets for one arm.

    Args:
        model: The world's MjModel (read only).
        side: ``"left"`` or ``"right"``.
        orientation_weight: Metres of position error worth one radian of orientation error.
    """

    def __init__(self, model: mujoco.MjModel, side: str, orientation_weight: float = 0.25,
                 damping: float = 1e-3, posture_gain: float = 0.02) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.side = side
        self._site = model.site(f"{side}_palm_site").id
        joints = [model.joint(f"{side}_j{i}").id for i in range(1, N_ARM_JOINTS + 1)]
        self._qadr = np.array([model.jnt_qposadr[j] for j in joints])
        self._dadr = np.array([model.jnt_dofadr[j] for j in joints])
        self.limits_rad = np.array([model.jnt_range[j] for j in joints])
        self.orientation_weight = orientation_weight
        self.damping = damping
        self.posture_gain = posture_gain
        self._jp = np.zeros((3, model.nv))
        self._jr = np.zeros((3, model.nv))

    def forward(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Palm position (3) and rotation matrix (3x3) in the world frame for 7 joint angles."""
        self.data.qpos[self._qadr] = q_arm
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self._site].copy(), self.data.site_xmat[self._site].reshape(3, 3).copy()

    def solve(self, target_pos_m: np.ndarray, target_rot: np.ndarray | None, q_init: np.ndarray,
              q_posture: np.ndarray | None = None, iterations: int = 30,
              tol_m: float = 1e-3, tol_rad: float = 1e-2) -> IKResult:
        """Iterate from ``q_init`` toward the palm target; ``target_rot`` None = position only."""
        m, d = self.model, self.data
        q = np.clip(np.asarray(q_init, dtype=np.float64).copy(), self.limits_rad[:, 0], self.limits_rad[:, 1])
        posture = q.copy() if q_posture is None else np.asarray(q_posture, dtype=np.float64)
        w = self.orientation_weight
        err_p = err_r = np.inf
        for _ in range(iterations):
            d.qpos[self._qadr] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            pos = d.site_xpos[self._site]
            e_pos = target_pos_m - pos
            err_p = float(np.linalg.norm(e_pos))
            if target_rot is not None:
                rot = d.site_xmat[self._site].reshape(3, 3)
                e_rot = rotation_log(target_rot @ rot.T)
                err_r = float(np.linalg.norm(e_rot))
            else:
                e_rot = np.zeros(3)
                err_r = 0.0
            if err_p < tol_m and err_r < tol_rad:
                break
            mujoco.mj_jacSite(m, d, self._jp, self._jr, self._site)
            jp = self._jp[:, self._dadr]
            if target_rot is not None:
                jac = np.vstack([jp, w * self._jr[:, self._dadr]])
                err = np.concatenate([e_pos, w * e_rot])
            else:
                jac, err = jp, e_pos
            jjt = jac @ jac.T + self.damping * np.eye(jac.shape[0])
            pinv = jac.T @ np.linalg.solve(jjt, np.eye(jac.shape[0]))
            dq = pinv @ err
            null = np.eye(N_ARM_JOINTS) - pinv @ jac
            dq += null @ (self.posture_gain * (posture - q))
            step = np.linalg.norm(dq)
            if step > 0.3:
                dq *= 0.3 / step
            q = np.clip(q + dq, self.limits_rad[:, 0], self.limits_rad[:, 1])
        return IKResult(q, err_p, err_r, bool(err_p < 5 * tol_m and err_r < 5 * tol_rad))


def rotation_log(r: np.ndarray) -> np.ndarray:
    """Axis-angle vector of a rotation matrix (world frame), the angle at most π."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, r.ravel())
    if quat[0] < 0:
        quat = -quat
    vel = np.zeros(3)
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


def rot_x(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
