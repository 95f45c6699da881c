"""Compensation (paper §IV-B): the angle the controller was commanded to hold, from the measured one.

Under impedance control the measured angle lags the commanded one by τ/K. As in the paper,
the left arm's joints 1, 4 and 6 get ``angle += c × torque``. The paper's c = 0.001 rad/N·m is
its robot's deviation per torque; ours is 1/K of our hard-mode gains
(:func:`studio.sim.impedance.compensation_rad_per_nm`): j1 1/440 = 0.0023, j4 1/264 = 0.0038,
j6 1/52.8 = 0.019 rad/N·m. Hard mode because the policy runs in hard mode throughout. The torque
reading is the torque the joint exerts against the contact, so q + τ/K is the angle the
controller was commanded to hold.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from studio.sim.impedance import compensation_rad_per_nm
from studio.sim.types import N_JOINTS, ImpedanceMode

#: Left-arm joints (1..7) whose angle is compensated by c × torque (paper §IV-B).
COMPENSATED_LEFT_JOINTS = (1, 4, 6)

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
