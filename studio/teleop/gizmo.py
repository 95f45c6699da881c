"""Gizmo teleoperation: a palm pose per hand (dragged in the 3D view) -> IK -> 7 joint targets.

The viser transform controls call :meth:`GizmoSource.set_palm_target` from viser's thread
pool; IK (:class:`~studio.control.mink_ik.MinkArmIK`: mink's differential IK with joint,
speed and collision limits, so a drag cannot drive a hand into the mattress, a rail or the
other arm) runs there on the solver's private model copy (never the live simulation), outside
the lock the control thread reads the targets under, so a slow solve never delays
:meth:`GizmoSource.command`. The world's command-rate limit turns a fast drag into a smooth
motion through the impedance controller.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

import studio  # noqa: F401  (MUJOCO_GL)
import mujoco

from studio.control.ik import ArmIK, IKResult
from studio.control.mink_ik import MinkArmIK
from studio.control.source import CommandSource, LiveSourceInfo
from studio.sim.types import ARM_SIDES, N_ARM_JOINTS, N_JOINTS, Command, ImpedanceMode, Observation
from studio.teleop.exceptions import GizmoTargetError


def wxyz_to_matrix(wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``[w, x, y, z]``."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(wxyz, dtype=np.float64))
    return mat.reshape(3, 3)


def matrix_to_wxyz(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` (w >= 0) of a rotation matrix."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(rot, dtype=np.float64).ravel())
    return quat if quat[0] >= 0 else -quat


class GizmoSource(CommandSource):
    """Hand gizmos as a command source.

    Args:
        model: The world's MjModel (read only; the IK keeps its own MjData).
        initial_joint_angles_rad: The 14 joint targets held until the first drag.
        mode: Impedance mode of the commands (the operator's soft/hard key sets ``mode``).
    """

    name = "gizmo"
    live = LiveSourceInfo(operator_driven=True, description="the gizmos")

    def __init__(self, model: mujoco.MjModel, initial_joint_angles_rad: np.ndarray,
                 mode: ImpedanceMode = ImpedanceMode.SOFT) -> None:
        self._ik = {side: MinkArmIK(model, side) for side in ARM_SIDES}
        self._solving = {side: threading.Lock() for side in ARM_SIDES}  # one solve per arm at a time
        # where the held targets put a palm (the 3D view asks 40 times a second): its own kinematics,
        # so that it never waits for a solve
        self._fk = {side: ArmIK(model, side) for side in ARM_SIDES}
        self._fk_lock = threading.Lock()
        self._mutex = threading.Lock()  # the held targets: never held through a solve
        self._q_rad = self._checked_joints(initial_joint_angles_rad)
        self.mode = ImpedanceMode(mode)
        self.last_result: dict[str, IKResult | None] = {side: None for side in ARM_SIDES}
        self._pending_input: dict[str, Any] | None = None
        self._held_generation = 0

    @staticmethod
    def _checked_joints(q_rad: np.ndarray) -> np.ndarray:
        q = np.asarray(q_rad, dtype=np.float64).ravel().copy()
        if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
            raise GizmoTargetError(f"expected {N_JOINTS} finite joint angles, got shape {q.shape}")
        return q

    def hold(self, joint_angles_rad: np.ndarray) -> None:
        """Hold these 14 joint targets (after a reset or when this source takes over)."""
        q = self._checked_joints(joint_angles_rad)
        with self._mutex:
            self._q_rad = q
            self._held_generation += 1  # a solve begun before this hold is dropped

    def reset(self, observation: Observation) -> None:
        self.hold(observation.commanded_angles_rad)

    def palm_pose(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """Where the held targets put one palm: position (m) and ``wxyz``, world frame."""
        arm = self._arm(side)
        with self._mutex:
            q_arm = self._q_rad[arm].copy()
        with self._fk_lock:
            pos, rot = self._fk[side].forward(q_arm)
        return pos, matrix_to_wxyz(rot)

    def set_palm_target(self, side: str, position_m: np.ndarray, wxyz: np.ndarray) -> IKResult:
        """Solve IK for one palm pose and hold the result (the other arm keeps its targets).

        The solve stops short of the mattress, the rails and the other arm (its held targets):
        a target inside them gives the nearest reachable pose, ``converged`` False.

        Raises:
            GizmoTargetError: Unknown side, non-finite position, or a zero/non-finite quaternion.
        """
        arm = self._arm(side)
        pos = np.asarray(position_m, dtype=np.float64).ravel()
        quat = np.asarray(wxyz, dtype=np.float64).ravel()
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise GizmoTargetError(f"palm position must be 3 finite numbers (m), got {pos.tolist()}")
        norm = float(np.linalg.norm(quat)) if quat.shape == (4,) and np.all(np.isfinite(quat)) else 0.0
        if norm < 1e-6:
            raise GizmoTargetError(f"palm orientation must be a non-zero quaternion [w, x, y, z], got {quat.tolist()}")
        rot = wxyz_to_matrix(quat / norm)
        other = self._arm(self._other(side))
        with self._solving[side]:
            with self._mutex:
                q_arm, q_other = self._q_rad[arm].copy(), self._q_rad[other].copy()
                generation = self._held_generation
            result = self._ik[side].solve(pos, rot, q_arm, q_other=q_other, iterations=30)
            with self._mutex:
                if generation != self._held_generation:  # reset or handed over meanwhile
                    return result
                self._q_rad[arm] = result.joint_angles_rad
                self.last_result[side] = result
                self._pending_input = {"type": "gizmo", "side": side, "position_m": pos.tolist(),
                                       "wxyz": (quat / norm).tolist(), "ik_converged": result.converged,
                                       "ik_position_error_m": result.position_error_m}
        return result

    def set_operator_mode(self, mode: ImpedanceMode) -> None:
        self.mode = ImpedanceMode(mode)

    def take_input(self) -> dict[str, Any] | None:
        """The last gizmo target since the previous call (written into the recording)."""
        with self._mutex:
            out, self._pending_input = self._pending_input, None
        return out

    @property
    def joint_targets_rad(self) -> np.ndarray:
        with self._mutex:
            return self._q_rad.copy()

    def command(self, observation: Observation) -> Command:
        with self._mutex:
            q = self._q_rad.copy()
        return Command.from_array(q, self.mode, self.name)

    @staticmethod
    def _other(side: str) -> str:
        return ARM_SIDES[1 - ARM_SIDES.index(side)]

    @staticmethod
    def _arm(side: str) -> slice:
        if side not in ARM_SIDES:
            raise GizmoTargetError(f"side must be one of {ARM_SIDES}, got {side!r}")
        start = ARM_SIDES.index(side) * N_ARM_JOINTS
        return slice(start, start + N_ARM_JOINTS)
