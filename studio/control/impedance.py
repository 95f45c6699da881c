"""Moved to :mod:`studio.sim.impedance` (the law the world's actuators apply).

Kept only so ``policy/`` and ``studio/evaluation/``, which this branch does not edit, keep
importing; the lead deletes it once their imports name ``studio.sim.impedance``.
"""

from studio.sim.impedance import (MAX_COMMAND_RATE_RAD_S, STIFFNESS_SCALE_NM_PER_RAD, ImpedanceController,
                                  compensation_rad_per_nm, joint_gains)

__all__ = ["MAX_COMMAND_RATE_RAD_S", "STIFFNESS_SCALE_NM_PER_RAD", "ImpedanceController", "compensation_rad_per_nm",
           "joint_gains"]
