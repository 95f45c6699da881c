"""The gizmo's inverse kinematics through mink: a palm pose → 7 joint targets that stay out of
the mattress, the bed rails and the other arm.

One arm's solve is a sequence of mink's differential IK steps (a quadratic programme each,
solved by DAQP) on a private kinematic copy of the world's model:

* **tasks**: the palm site's pose (`FrameTask`: 1 per metre of position error, 0.25 per
  radian of orientation, the weighting of the demonstrator's IK) and a light posture task toward
  the start angles (keeps the redundant elbow where it was);
* **constraints**: every degree of freedom but this arm's 7 frozen (`DofFreezingTask`: the
  other arm at its held targets, the mannequin where it lies);
* **limits**: the joint ranges (`ConfigurationLimit`), a joint speed per pseudo-time step
  (`VelocityLimit`), and `CollisionAvoidanceLimit` between this arm's hand and forearm and the
  mattress, the rails and the other arm's links, at least :data:`CLEARANCE_M` apart.

The mannequin is left out of the collision pairs on purpose: the task is contact with it (the
palm presses under the neck and lifts the upper body), which a distance limit would forbid.
The scripted demonstrator keeps the damped-least-squares solver of :mod:`studio.control.ik`:
with this solver it still scores 180/180, but its joint trajectories move by up to 0.33 rad (the
redundancy resolved elsewhere), and its episodes trained the shipped policies and relabel their
rollouts (docs/research/demonstrator.md, "The demonstrator through mink").

The copy follows the live model's body placements at every solve (the bed moves with its
height). In the world's own model the two arms' geoms do not collide with each other (their
contact bits exclude it, for the physics' sake); the copy sets those bits so that the limit
sees the other arm.
"""

from __future__ import annotations

import copy

import numpy as np

import studio  # noqa: F401  (MUJOCO_GL)
import mink
import mujoco

from studio.control.ik import IKResult, rotation_log
from studio.sim.types import ARM_SIDES, N_ARM_JOINTS

#: the least distance the limit keeps between a hand or forearm and the mattress, a rail or the other arm
CLEARANCE_M = 0.005
#: how near a pair must come before the limit acts on it
DETECTION_M = 0.10
#: pseudo-time of one differential step and each joint's speed in it: at most 0.075 rad a step
STEP_S = 0.05
JOINT_SPEED_RAD_S = 1.5
#: the environment each arm keeps its distance from (the mannequin is not: see the module's note)
OBSTACLE_GEOMS = ("mattress", "rail_post_a", "rail_post_b", "rail_bar")
_ARM_GEOMS = ("upper_arm_geom", "forearm_geom", "palm", "fingers")
_OWN_GEOMS = ("forearm_geom", "palm", "fingers")  # what of this arm keeps clear (its shoulder cannot reach)


class MinkArmIK:
    """Solve palm-site pose targets for one arm with mink (see the module docstring).

    Args:
        model: The world's MjModel (read only: a private copy is solved on, its body
            placements refreshed from this one at every solve).
        side: ``"left"`` or ``"right"``.
        orientation_weight: Metres of position error worth one radian of orientation error.
        posture_cost: The posture task's weight per joint (radians), against 1 per metre.
    """

    def __init__(self, model: mujoco.MjModel, side: str, orientation_weight: float = 0.25,
                 posture_cost: float = 1e-2) -> None:
        if side not in ARM_SIDES:
            raise ValueError(f"side must be one of {ARM_SIDES}, got {side!r}")
        self.live_model = model
        self.model = copy.deepcopy(model)
        other = ARM_SIDES[1 - ARM_SIDES.index(side)]
        arm_bit = 1 << 5  # a contact bit the world does not use: the two arms' geoms see each other here
        for name in _ARM_GEOMS:
            for s in ARM_SIDES:
                g = self.model.geom(f"{s}_{name}").id
                self.model.geom_contype[g] |= arm_bit
                self.model.geom_conaffinity[g] |= arm_bit
        self.side = side
        self.orientation_weight = orientation_weight
        joints = [self.model.joint(f"{side}_j{i}").id for i in range(1, N_ARM_JOINTS + 1)]
        self._qadr = np.array([self.model.jnt_qposadr[j] for j in joints])
        self._dadr = np.array([self.model.jnt_dofadr[j] for j in joints])
        other_joints = [self.model.joint(f"{other}_j{i}").id for i in range(1, N_ARM_JOINTS + 1)]
        self._other_qadr = np.array([self.model.jnt_qposadr[j] for j in other_joints])
        self.limits_rad = np.array([self.model.jnt_range[j] for j in joints])
        self.configuration = mink.Configuration(self.model)
        self._site = self.model.site(f"{side}_palm_site").id
        self.palm_task = mink.FrameTask(f"{side}_palm_site", "site", position_cost=1.0,
                                        orientation_cost=orientation_weight)
        posture = np.zeros(self.model.nv)
        posture[self._dadr] = posture_cost
        self.posture_task = mink.PostureTask(self.model, cost=posture)
        frozen = sorted(set(range(self.model.nv)) - set(int(d) for d in self._dadr))
        self.freeze = mink.DofFreezingTask(self.model, dof_indices=frozen)
        own = [f"{side}_{name}" for name in _OWN_GEOMS]
        others = [f"{other}_{name}" for name in _ARM_GEOMS]
        self.collision = mink.CollisionAvoidanceLimit(
            self.model, geom_pairs=[(own, list(OBSTACLE_GEOMS)), (own, others)],
            minimum_distance_from_collisions=CLEARANCE_M, collision_detection_distance=DETECTION_M)
        self.limits = [mink.ConfigurationLimit(self.model),
                       mink.VelocityLimit(self.model, {f"{side}_j{i}": JOINT_SPEED_RAD_S
                                                       for i in range(1, N_ARM_JOINTS + 1)}),
                       self.collision]

    def _refresh(self) -> None:
        """The live model's body placements (the bed's height) into the private copy."""
        self.model.body_pos[:] = self.live_model.body_pos

    def _set(self, q_arm: np.ndarray, q_other: np.ndarray | None) -> None:
        q = self.configuration.q.copy()
        q[self._qadr] = q_arm
        if q_other is not None:
            q[self._other_qadr] = q_other
        self.configuration.update(q)

    def forward(self, q_arm: np.ndarray, q_other: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Palm position (3) and rotation matrix (3x3) in the world frame for 7 joint angles."""
        self._refresh()
        self._set(np.asarray(q_arm, dtype=np.float64), q_other)
        data = self.configuration.data
        return data.site_xpos[self._site].copy(), data.site_xmat[self._site].reshape(3, 3).copy()

    def solve(self, target_pos_m: np.ndarray, target_rot: np.ndarray | None, q_init: np.ndarray,
              q_other: np.ndarray | None = None, q_posture: np.ndarray | None = None, iterations: int = 30,
              tol_m: float = 1e-3, tol_rad: float = 1e-2) -> IKResult:
        """Step from ``q_init`` toward the palm target (``target_rot`` None: position only), the
        other arm held at ``q_other`` (its current place when None)."""
        self._refresh()
        q0 = np.clip(np.asarray(q_init, dtype=np.float64), self.limits_rad[:, 0], self.limits_rad[:, 1])
        self._set(q0, q_other)
        posture = self.configuration.q.copy()
        if q_posture is not None:
            posture[self._qadr] = q_posture
        self.posture_task.set_target(posture)
        rotation = mink.SO3.from_matrix(target_rot) if target_rot is not None else mink.SO3.identity()
        self.palm_task.set_target(mink.SE3.from_rotation_and_translation(rotation, np.asarray(target_pos_m, float)))
        self.palm_task.set_orientation_cost(0.0 if target_rot is None else self.orientation_weight)
        data = self.configuration.data
        err_p = err_r = np.inf
        step_s = STEP_S
        clearance = self.clearance_m()
        for _ in range(iterations):
            err_p, err_r = self._errors(target_pos_m, target_rot)
            if err_p < tol_m and err_r < tol_rad:
                break
            try:
                velocity = mink.solve_ik(self.configuration, [self.palm_task, self.posture_task], step_s, "daqp",
                                         damping=1e-3, limits=self.limits, constraints=[self.freeze])
            except mink.NoSolutionFound:
                break  # boxed in (e.g. already at the clearance): hold what was reached
            before_q, before_clearance = self.configuration.q.copy(), clearance
            self.configuration.integrate_inplace(velocity, step_s)
            clearance = self.clearance_m()
            if clearance < 0.0 and clearance < before_clearance:
                # the limit is linear in the joints, the distance is not: a step that cuts in is taken back and halved
                self.configuration.update(before_q)
                clearance = before_clearance
                step_s /= 2
                if step_s < STEP_S / 16:
                    break
        else:
            err_p, err_r = self._errors(target_pos_m, target_rot)
        q = np.clip(data.qpos[self._qadr].copy(), self.limits_rad[:, 0], self.limits_rad[:, 1])
        return IKResult(q, err_p, err_r, bool(err_p < 5 * tol_m and err_r < 5 * tol_rad))

    def _errors(self, target_pos_m: np.ndarray, target_rot: np.ndarray | None) -> tuple[float, float]:
        data = self.configuration.data
        err_p = float(np.linalg.norm(np.asarray(target_pos_m) - data.site_xpos[self._site]))
        if target_rot is None:
            return err_p, 0.0
        rot = data.site_xmat[self._site].reshape(3, 3)
        return err_p, float(np.linalg.norm(rotation_log(target_rot @ rot.T)))

    def clearance_m(self) -> float:
        """The least distance now between this arm's hand / forearm and an obstacle or the other arm."""
        data = self.configuration.data
        best = np.inf
        for a, b in self.collision.geom_id_pairs:
            best = min(best, mujoco.mj_geomDistance(self.model, data, a, b, DETECTION_M * 10, None))
        return float(best)
