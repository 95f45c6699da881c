"""`studio bench ik`: the gizmo's IK per solve, mink's (the gizmo's) beside the hand-written damped
least squares (the demonstrator's), on the same targets.

Two target sets per arm, each solve warm-started from the last, as a drag does:

* ``drag``: a random walk of the palm target from the initial pose, 5 mm and 1.5° a move (one
  viser update of a steady drag), 200 moves, kept above the mattress;
* ``plunge``: straight down from the initial pose into the mattress in 1 cm moves, to 10 cm below
  its top: what the collision limit is for.

Each row gives the ms per solve (p50 / p99), the position error left (mm, p50), and how deep the
hand or forearm ended inside the mattress or the other arm (mm, worst; 0 = never inside).
"""

from __future__ import annotations

import time

import numpy as np

import studio  # noqa: F401  (MUJOCO_GL)
import mujoco

from studio.control.ik import ArmIK
from studio.control.mink_ik import MinkArmIK
from studio.sim import World, WorldConfig
from studio.sim.types import ARM_SIDES
from studio.sim.world import INITIAL_JOINT_ANGLES_RAD

DRAG_MOVES = 200
DRAG_STEP_M = 0.005
DRAG_STEP_RAD = np.deg2rad(1.5)
PLUNGE_STEP_M = 0.01
PLUNGE_DEPTH_M = 0.10
_HAND = ("palm", "fingers", "forearm_geom")
_ARM = ("upper_arm_geom", "forearm_geom", "palm", "fingers")


def _rot(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, axis / np.linalg.norm(axis), angle_rad)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)


def _targets(world: World, side: str, rng: np.random.Generator) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    q = INITIAL_JOINT_ANGLES_RAD[:7] if side == "left" else INITIAL_JOINT_ANGLES_RAD[7:]
    pos0, rot0 = ArmIK(world.model, side).forward(q)
    top_m = world.bed_height_cm / 100.0
    drag, pos, rot = [], pos0.copy(), rot0.copy()
    for _ in range(DRAG_MOVES):
        step = rng.normal(size=3)
        pos = pos + DRAG_STEP_M * step / np.linalg.norm(step)
        pos[2] = max(pos[2], top_m + 0.15)  # a drag above the bed; the plunge is the other set
        rot = _rot(rng.normal(size=3), DRAG_STEP_RAD) @ rot
        drag.append((pos.copy(), rot.copy()))
    depth = np.arange(PLUNGE_STEP_M, pos0[2] - top_m + PLUNGE_DEPTH_M + 1e-9, PLUNGE_STEP_M)
    plunge = [(pos0 - [0.0, 0.0, dz], rot0) for dz in depth]
    return {"drag": drag, "plunge": plunge}


def _inside_mm(world: World, data: mujoco.MjData, side: str) -> float:
    """How deep this arm's hand / forearm is in the mattress, a rail or the other arm (mm, 0 if not)."""
    m = world.model
    other = ARM_SIDES[1 - ARM_SIDES.index(side)]
    obstacles = ["mattress", "rail_post_a", "rail_post_b", "rail_bar"] + [f"{other}_{g}" for g in _ARM]
    least = min(mujoco.mj_geomDistance(m, data, m.geom(f"{side}_{g}").id, m.geom(o).id, 1.0, None)
                for g in _HAND for o in obstacles)
    return max(0.0, -least * 1000.0)


def _run_set(world: World, side: str, solver: str, targets: list[tuple[np.ndarray, np.ndarray]]) -> dict:
    m = world.model
    own = slice(0, 7) if side == "left" else slice(7, 14)
    other = slice(7, 14) if side == "left" else slice(0, 7)
    q, q_other = INITIAL_JOINT_ANGLES_RAD[own].copy(), INITIAL_JOINT_ANGLES_RAD[other].copy()
    ik = ArmIK(m, side) if solver == "dls" else MinkArmIK(m, side)
    check = mujoco.MjData(m)
    check.qpos[:] = world.data.qpos
    qadr = ArmIK(m, side)._qadr
    check.qpos[ArmIK(m, ARM_SIDES[1 - ARM_SIDES.index(side)])._qadr] = q_other
    solve_ms, error_mm, inside_mm = [], [], 0.0
    for pos, rot in targets:
        t0 = time.perf_counter()
        if solver == "dls":
            result = ik.solve(pos, rot, q, iterations=30)
        else:
            result = ik.solve(pos, rot, q, q_other=q_other, iterations=30)
        solve_ms.append((time.perf_counter() - t0) * 1000.0)
        q = result.joint_angles_rad
        error_mm.append(result.position_error_m * 1000.0)
        check.qpos[qadr] = q
        mujoco.mj_kinematics(m, check)
        inside_mm = max(inside_mm, _inside_mm(world, check, side))
    return {"solves": len(targets), "solve_ms_p50": round(float(np.percentile(solve_ms, 50)), 3),
            "solve_ms_p99": round(float(np.percentile(solve_ms, 99)), 3),
            "position_error_mm_p50": round(float(np.percentile(error_mm, 50)), 2),
            "deepest_inside_mm": round(inside_mm, 1)}


def run(seed: int = 0) -> dict:
    """Run the benchmark; returns the figures of ``studio bench ik``."""
    world = World(WorldConfig(render=False))
    world.reset(bed_height_cm=65.0)
    rng = np.random.default_rng(seed)
    rows: dict[str, dict] = {}
    for side in ARM_SIDES:
        for kind, targets in _targets(world, side, rng).items():
            for solver in ("dls", "mink"):
                rows[f"{solver}/{kind}/{side}"] = _run_set(world, side, solver, targets)
    summary = {}
    for solver in ("dls", "mink"):
        mine = [r for k, r in rows.items() if k.startswith(solver + "/")]
        summary[solver] = {"solve_ms_p50": max(r["solve_ms_p50"] for r in mine),
                           "solve_ms_p99": max(r["solve_ms_p99"] for r in mine),
                           "deepest_inside_mm": max(r["deepest_inside_mm"] for r in mine)}
    return {"benchmark": "ik", "bed_height_cm": 65.0, "iterations_per_solve": 30,
            "dls": summary["dls"], "mink": summary["mink"], "rows": rows}
