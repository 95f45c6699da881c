"""Joint-space impedance control: tau = K (q_cmd - q) - D qdot + gravity compensation.

The law is written into MuJoCo's actuators (gain = K, bias = -K q - D qdot, with
``actuatorgravcomp`` routing gravity compensation through the same actuators), so the
2 ms physics loop runs entirely in C and the actuator ``forcerange`` saturates the total
torque. Switching soft/hard swaps K and D in place: the target is unchanged, so the torque
changes only by (K_new - K_old)(q_cmd - q), which is what the gains imply and nothing more.

Gains were calibrated so a hand pushed at the reference pose (the demonstrator's pose above
the bed) deflects 1 cm under 3 N (soft) and 1 cm under 8 N (hard), the paper's figures;
``tests/test_impedance.py`` measures it in simulation.
"""

from __future__ import annotations

import mujoco
import numpy as np

from studio.sim.types import N_ARM_JOINTS, ImpedanceMode

# Relative stiffness per joint j1..j7 (shoulder heavy, wrist light), scaled per mode.
_PROFILE = np.array([1.0, 1.0, 0.45, 0.6, 0.12, 0.12, 0.10])
# N·m/rad for profile value 1.0; calibrated (see tests/test_impedance.py and `studio bench sim`).
STIFFNESS_SCALE_NM_PER_RAD = {ImpedanceMode.SOFT: 165.0, ImpedanceMode.HARD: 440.0}
_DAMPING_RATIO = 0.9
# Rough joint-space inertia per joint (kg·m², arm links + armature) for the damping law.
_INERTIA_KG_M2 = np.array([0.45, 0.45, 0.06, 0.12, 0.01, 0.012, 0.008])

# Largest change of the commanded angle per second (rad/s): the joint velocity limit on commands.
MAX_COMMAND_RATE_RAD_S = 2.0


def joint_gains(mode: ImpedanceMode) -> tuple[np.ndarray, np.ndarray]:
    """Return (K [N·m/rad], D [N·m·s/rad]) for the 14 arm joints (left then right)."""
    k_arm = STIFFNESS_SCALE_NM_PER_RAD[ImpedanceMode(mode)] * _PROFILE
    d_arm = 2.0 * _DAMPING_RATIO * np.sqrt(k_arm * _INERTIA_KG_M2)
    return np.tile(k_arm, 2), np.tile(d_arm, 2)


def compensation_rad_per_nm(joint_index: int, mode: ImpedanceMode = ImpedanceMode.HARD) -> float:
    """Angle deviation per N·m of external torque at one arm joint (1..7) under impedance: 1/K.

    The paper's c = 0.001 rad/N·m is this number for its robot; ours follows from our gains.
    """
    k, _ = joint_gains(mode)
    return float(1.0 / k[joint_index - 1])


class ImpedanceController:
    """Writes the impedance law into the model's 14 arm actuators and tracks the mode.

    Args:
        model: The MuJoCo model whose first 14 actuators drive left j1..j7, right j1..j7.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        if model.nu < 2 * N_ARM_JOINTS:
            raise ValueError(f"model has {model.nu} actuators, expected {2 * N_ARM_JOINTS}")
        self._model = model
        self.mode = ImpedanceMode.SOFT
        for i in range(2 * N_ARM_JOINTS):
            model.actuator_gaintype[i] = mujoco.mjtGain.mjGAIN_FIXED
            model.actuator_biastype[i] = mujoco.mjtBias.mjBIAS_AFFINE
            model.actuator_ctrllimited[i] = 0
        self.set_mode(ImpedanceMode.SOFT)

    def set_mode(self, mode: ImpedanceMode | str) -> None:
        """Swap K and D in place; takes effect on the next physics step."""
        mode = ImpedanceMode(mode)
        k, d = joint_gains(mode)
        m = self._model
        for i in range(2 * N_ARM_JOINTS):
            m.actuator_gainprm[i, 0] = k[i]
            m.actuator_biasprm[i, :3] = (0.0, -k[i], -d[i])
        self.mode = mode

    @property
    def gains(self) -> tuple[np.ndarray, np.ndarray]:
        return joint_gains(self.mode)
