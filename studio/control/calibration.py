"""Measure what the impedance gains do at the hand: push it in simulation, read the deflection.

The paper specifies the modes by hand compliance (soft: 1 cm under 3 N, hard: 1 cm under
8 N); these functions are how the gains in :mod:`studio.sim.impedance` were calibrated,
and how tests and `studio bench sim` check them.
"""

from __future__ import annotations

import numpy as np

import studio  # noqa: F401
import mujoco

from studio.control.ik import ArmIK, rot_x, rot_y
from studio.sim.types import Command, ImpedanceMode
from studio.sim.world import DEFAULT_BED_HEIGHT_CM, INITIAL_JOINT_ANGLES_RAD, World

# Reference pose for the push test: each palm in free air in front of its shoulder, above the
# mannequin (bed at its default 65 cm), palm down, elbow bent.
REFERENCE_PALM_POS_M = {"left": np.array([-0.42, 0.30, 0.98]), "right": np.array([0.02, 0.30, 0.98])}
_SEED_ARM_RAD = np.array([0.5, 0.2, 0.0, 1.2, 0.0, 0.3, 0.0])
PALM_DOWN = rot_y(np.pi) @ rot_x(np.pi / 2)


def reference_pose(world: World) -> np.ndarray:
    """14 joint angles that put both palms at :data:`REFERENCE_PALM_POS_M`."""
    q = INITIAL_JOINT_ANGLES_RAD.copy()
    for k, side in enumerate(("left", "right")):
        ik = ArmIK(world.model, side)
        res = ik.solve(REFERENCE_PALM_POS_M[side], PALM_DOWN, _SEED_ARM_RAD, iterations=300)
        q[7 * k:7 * k + 7] = res.joint_angles_rad
    return q


def hand_deflection_m(world: World, side: str, mode: ImpedanceMode, force_n: float,
                      direction: np.ndarray = np.array([0.0, 0.0, -1.0]), settle_s: float = 2.0) -> float:
    """Push one palm with ``force_n`` along ``direction`` and return its steady deflection along it."""
    direction = np.asarray(direction, dtype=np.float64)
    direction = direction / np.linalg.norm(direction)
    q_ref = reference_pose(world)
    cmd = Command.from_array(q_ref, mode, "calibration")
    world.reset(bed_height_cm=DEFAULT_BED_HEIGHT_CM)
    steps = int(settle_s / 0.05)
    for _ in range(3 * steps):  # reach the pose (rate-limited) and come to rest
        world.step(cmd)
    site = world.model.site(f"{side}_palm_site").id
    body = world.model.site_bodyid[site]
    before = world.data.site_xpos[site].copy()
    d = world.data
    for _ in range(steps):
        d.qfrc_applied[:] = 0.0
        mujoco.mj_applyFT(world.model, d, force_n * direction, np.zeros(3), d.site_xpos[site], body, d.qfrc_applied)
        world.step(cmd)
    after = world.data.site_xpos[site].copy()
    d.qfrc_applied[:] = 0.0
    return float(np.dot(after - before, direction))
