"""Retargeting: operator segment orientations -> the robot's 14 joint angles, and back.

Frames
------
Pose-stream quaternions are ``[w, x, y, z]`` in the **mocap world** frame, the frame of BVH
files and of Perception Neuron's Axis software: right-handed, **y up**, the operator facing
**+z**, the operator's left **+x**. The robot's world is **z up**, the robot facing **+y**,
its left **-x**. A mocap vector ``(x, y, z)`` is the robot-world vector ``(-x, z, y)``
(a half turn about ``(0, 1, 1)/√2``), so an operator facing +z drives a robot facing +y, left
arm to left arm.

A segment quaternion rotates vectors from the segment's own frame into the mocap world (a
BVH joint's world rotation). How a sensor sits on the limb does not matter: retargeting uses
only each segment's rotation since calibration measured in the world frame,
``Δ = q(t) · q_ref⁻¹``, in which a fixed sensor-to-limb offset cancels. The heading of the
mocap world does matter: at calibration the operator must face the mocap world's +z.

Calibration
-----------
The operator holds the robot's **initial posture** (upper arms hanging by the sides, a little
out; elbows bent about 126° so the forearms point forward and up; palms turned up and back)
and sends ``{"type": "calibrate"}``. That frame becomes the reference: it means "the robot's
initial pose" (or another pose, below). Afterwards each segment's robot link is turned by that
segment's ``Δ`` (converted to robot-world axes) from the link's orientation in that pose.

Joints
------
Upper arm relative to the (fixed) torso → j1, j2, j3, the Euler decomposition in the joint
axes' order (flexion about x, abduction about y, rotation about the arm). Forearm relative
to the upper arm → j4 (elbow, from the direction of the forearm) and j5 (twist about the
forearm). Hand relative to the forearm → j6 (wrist pitch, from the direction of the hand's
y axis) and j7 (wrist yaw). Rotation the robot cannot make (the forearm bending sideways,
the hand twisting about its own length) is dropped. Angles are clipped to the joint limits.
The right arm's joint axes are the mirror image of the left arm's; the same decomposition
serves both. The stream carries no torso segment, so upper arms are measured against the
world: turning one's body after calibrating turns the commanded arms — recalibrate. When
the stream carries the torso segment (:data:`TORSO_SEGMENT`, ``Spine``) in the frame and in
the reference, every arm segment is first carried back by the torso's own rotation since
calibration, ``q_ref(torso) · q(torso)⁻¹``, so walking and turning move no joint.

Calibration poses
-----------------
The reference need not be the robot's initial pose: :func:`calibration_pose_rad` gives the
robot joint angles of a T-pose (upper arms out sideways, elbows straight, palms down), an
A-pose (upper arms 45° down) or a pose measured from the operator's bone directions
(upper arm from shoulder to elbow, forearm from elbow to wrist): the elbow angle is the
angle between the two, the upper-arm twist the plane they span. Real clips rarely start in
the robot's initial pose, whose elbow (140.4°) sits 2.8° short of its limit.

Partial frames
--------------
A segment missing from a frame keeps its last value. A segment that has no calibrated
reference keeps the robot's initial angles relative to its parent: with only ``RightHand``
streamed (a phone), only j6/j7 of the right arm move.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

import studio  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
import mujoco

from studio.sim.types import ARM_SIDES, JOINT_NAMES, N_ARM_JOINTS, N_JOINTS
from studio.teleop.exceptions import RetargetError

SEGMENTS: tuple[str, ...] = ("LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand")
#: the optional torso segment: when a stream carries it, the arms are measured against it
TORSO_SEGMENT = "Spine"
#: calibration poses a reference frame may stand for (besides one measured from bone directions)
CALIBRATION_POSES: tuple[str, ...] = ("initial", "tpose", "apose", "measured")

#: segment -> (MJCF body, joints driven by its rotation relative to its parent)
_SEGMENT_LINKS: dict[str, tuple[str, tuple[int, ...]]] = {}
for _side, _prefix in zip(ARM_SIDES, ("Left", "Right"), strict=True):
    _SEGMENT_LINKS[f"{_prefix}Arm"] = (f"{_side}_upper_arm", (1, 2, 3))
    _SEGMENT_LINKS[f"{_prefix}ForeArm"] = (f"{_side}_forearm", (4, 5))
    _SEGMENT_LINKS[f"{_prefix}Hand"] = (f"{_side}_hand", (6, 7))

#: robot-world coordinates of a mocap-world vector: (x, y, z) -> (-x, z, y); its own inverse
MOCAP_TO_ROBOT = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])

# Below this |cos(middle angle)| the first and last Euler axes line up (gimbal lock).
_GIMBAL_EPS = 1e-9


# ---------------------------------------------------------------- rotations
def quat_to_matrix(wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from unit quaternions (..., 4) ``[w, x, y, z]``."""
    q = np.asarray(wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) ``[w, x, y, z]`` with w ≥ 0 from rotation matrices (..., 3, 3)."""
    m = np.asarray(rot, dtype=np.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Shepperd: every form below is exact; pick per matrix the one with the largest divisor.
    forms = np.stack([
        np.stack([1 + m00 + m11 + m22, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                  m[..., 1, 0] - m[..., 0, 1]], axis=-1),
        np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22, m[..., 0, 1] + m[..., 1, 0],
                  m[..., 0, 2] + m[..., 2, 0]], axis=-1),
        np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m00 + m11 - m22,
                  m[..., 1, 2] + m[..., 2, 1]], axis=-1),
        np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                  1 - m00 - m11 + m22], axis=-1),
    ], axis=-2)
    pick = np.argmax(np.stack([m00 + m11 + m22, m00, m11, m22], axis=-1), axis=-1)
    q = np.take_along_axis(forms, pick[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def axis_rotation(axis: np.ndarray, angle_rad: np.ndarray | float) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about a unit ``axis`` by ``angle_rad`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    angle = np.asarray(angle_rad, dtype=np.float64)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def mocap_to_robot(rot_mocap: np.ndarray) -> np.ndarray:
    """A rotation written in mocap-world axes, rewritten in robot-world axes."""
    return MOCAP_TO_ROBOT @ rot_mocap @ MOCAP_TO_ROBOT.T


def robot_to_mocap(rot_robot: np.ndarray) -> np.ndarray:
    """A rotation written in robot-world axes, rewritten in mocap-world axes."""
    return MOCAP_TO_ROBOT.T @ rot_robot @ MOCAP_TO_ROBOT


# ------------------------------------------------------------ joint groups
@dataclass(frozen=True)
class _JointGroup:
    """The 2 or 3 hinge joints of one robot link, all in that link's body.

    ``basis`` holds the joint axes as columns (a right-handed frame; for two joints the third
    column is their cross product) so that in basis coordinates the joints turn about
    e1, e2(, e3); ``flip_last`` says the third axis had to be negated to make it right-handed.
    """

    segment: str
    parent: str | None  # parent segment; None = the robot torso
    q_index: tuple[int, ...]  # indices into the 14 joint angles
    axes: np.ndarray  # (k, 3) unit axes in the body frame
    body_rot: np.ndarray  # body frame in its parent body's frame
    basis: np.ndarray
    flip_last: bool
    limits_rad: np.ndarray  # (k, 2)

    def local_rotation(self, q_rad: np.ndarray) -> np.ndarray:
        rot = self.body_rot.copy()
        for axis, angle in zip(self.axes, q_rad, strict=True):
            rot = rot @ axis_rotation(axis, angle)
        return rot

    def angles(self, local_rot: np.ndarray, q_prev_rad: np.ndarray) -> np.ndarray:
        """Joint angles whose rotation best matches ``local_rot`` (the link in its parent's frame)."""
        m = self.basis.T @ (self.body_rot.T @ local_rot) @ self.basis
        if len(self.axes) == 3:
            candidates = _euler_123(m, self._canonical(q_prev_rad))
        else:
            candidates = [_swing_twist_12(m)]
        limits = self.limits_rad.tolist()
        prev = [float(v) for v in q_prev_rad]
        best: list[float] = []
        best_cost = math.inf
        for cand in candidates:
            q = [_representative(v, lo, hi, ref)
                 for v, (lo, hi), ref in zip(self._canonical(cand), limits, prev, strict=True)]
            violation = sum(max(lo - v, 0.0) + max(v - hi, 0.0) for v, (lo, hi) in zip(q, limits, strict=True))
            cost = 1e3 * violation + sum(abs(v - r) for v, r in zip(q, prev, strict=True))
            if cost < best_cost:
                best, best_cost = q, cost
        return np.array([min(max(v, lo), hi) for v, (lo, hi) in zip(best, limits, strict=True)])

    def _canonical(self, q) -> list[float]:
        """Joint angles <-> angles about the basis axes (the same but the last if flipped)."""
        q = [float(v) for v in q]
        if self.flip_last:
            q[-1] = -q[-1]
        return q


def _euler_123(m: np.ndarray, prev: np.ndarray) -> list[tuple[float, float, float]]:
    """Both solutions of ``m = R1(a) R2(b) R3(c)`` (intrinsic, axes e1, e2, e3)."""
    sb = float(np.clip(m[0, 2], -1.0, 1.0))
    cb = float(np.hypot(m[1, 2], m[2, 2]))
    if cb < _GIMBAL_EPS:
        # gimbal lock: only a ± c is defined; keep the first angle where it was
        a = float(prev[0])
        rest = axis_rotation(np.array([1.0, 0.0, 0.0]), -a) @ m
        b = float(np.arctan2(rest[0, 2], rest[2, 2]))
        c = float(np.arctan2(rest[1, 0], rest[1, 1]))
        return [(a, b, c)]
    a = float(np.arctan2(-m[1, 2], m[2, 2]))
    b = float(np.arctan2(sb, cb))
    c = float(np.arctan2(-m[0, 1], m[0, 0]))
    return [(a, b, c), (a + np.pi, np.pi - b, c + np.pi)]


def _swing_twist_12(m: np.ndarray) -> tuple[float, float]:
    """``m ≈ R1(a) R2(b)``: a from where m sends e2 (R2 leaves e2 alone), b from the rest."""
    a = float(np.arctan2(m[2, 1], m[1, 1]))
    rest = axis_rotation(np.array([1.0, 0.0, 0.0]), -a) @ m
    b = float(np.arctan2(rest[0, 2], rest[2, 2]))
    return a, b


def _representative(angle: float, lo: float, hi: float, ref: float) -> float:
    """``angle + 2πk`` inside [lo, hi] nearest ``ref``, else the one nearest the range."""
    two_pi = 2.0 * math.pi
    base = angle + two_pi * round((ref - angle) / two_pi)
    options = [base + two_pi * k for k in (-2, -1, 0, 1, 2)]
    inside = [v for v in options if lo <= v <= hi]
    if inside:
        return min(inside, key=lambda v: abs(v - ref))
    return min(options, key=lambda v: max(lo - v, v - hi))


# --------------------------------------------------------------- retargeter
class Retargeter:
    """Segment orientations <-> joint angles for the robot in ``model``.

    Args:
        model: The world's MjModel (read only): joint axes, link frames and joint limits
            come from it.
        initial_joint_angles_rad: The robot pose the calibration reference stands for (14).

    Raises:
        RetargetError: If an arm link does not carry the hinge joints expected of it, or
            its joint axes are not mutually perpendicular.
    """

    def __init__(self, model: mujoco.MjModel, initial_joint_angles_rad: np.ndarray) -> None:
        q0 = np.asarray(initial_joint_angles_rad, dtype=np.float64)
        if q0.shape != (N_JOINTS,):
            raise RetargetError(f"expected {N_JOINTS} initial joint angles, got shape {q0.shape}")
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        self.groups: dict[str, _JointGroup] = {}
        self._torso_rot: dict[str, np.ndarray] = {}
        for segment in SEGMENTS:
            self.groups[segment] = self._group(model, data, segment)
        self.joint_limits_rad = np.array([model.jnt_range[model.joint(n).id] for n in JOINT_NAMES])
        self.initial_joint_angles_rad = q0.copy()
        self._initial_rot = self.link_rotations(q0)
        self._pose_rot_cache: dict[bytes, dict[str, np.ndarray]] = {}

    def _group(self, model: mujoco.MjModel, data: mujoco.MjData, segment: str) -> _JointGroup:
        body_name, numbers = _SEGMENT_LINKS[segment]
        side = body_name.split("_")[0]
        body = model.body(body_name)
        expected = [f"{side}_j{i}" for i in numbers]
        found = [model.joint(int(j)).name for j in range(body.jntadr[0], body.jntadr[0] + body.jntnum[0])]
        if found != expected:
            raise RetargetError(f"body {body_name!r} must carry joints {expected} in this order, has {found}")
        if any(model.jnt_type[model.joint(n).id] != mujoco.mjtJoint.mjJNT_HINGE for n in expected):
            raise RetargetError(f"joints {expected} of {body_name!r} must all be hinges")
        axes = np.array([model.jnt_axis[model.joint(n).id] for n in expected], dtype=np.float64)
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        gram = axes @ axes.T
        if not np.allclose(gram, np.eye(len(axes)), atol=1e-9):
            raise RetargetError(f"joint axes of {body_name!r} must be mutually perpendicular, got {axes.tolist()}")
        basis = axes.T.copy() if len(axes) == 3 else np.column_stack([axes[0], axes[1], np.cross(axes[0], axes[1])])
        flip_last = bool(np.linalg.det(basis) < 0)
        if flip_last:
            basis[:, 2] = -basis[:, 2]
        parent_body = model.body(int(body.parentid[0])).name
        parent = next((s for s, (b, _) in _SEGMENT_LINKS.items() if b == parent_body), None)
        if parent is None:
            self._torso_rot[segment] = data.xmat[model.body(parent_body).id].reshape(3, 3).copy()
        offset = (0 if side == ARM_SIDES[0] else N_ARM_JOINTS) - 1
        limits = np.array([model.jnt_range[model.joint(n).id] for n in expected])
        return _JointGroup(segment=segment, parent=parent, q_index=tuple(offset + i for i in numbers), axes=axes,
                           body_rot=quat_to_matrix(model.body_quat[body.id]), basis=basis, flip_last=flip_last,
                           limits_rad=limits)

    # ------------------------------------------------------------- forward
    def link_rotations(self, q_rad: np.ndarray) -> dict[str, np.ndarray]:
        """World rotation (robot axes) of each segment's robot link for 14 joint angles."""
        q = np.asarray(q_rad, dtype=np.float64)
        out: dict[str, np.ndarray] = {}
        for segment, group in self.groups.items():
            parent_rot = self._torso_rot[segment] if group.parent is None else out[group.parent]
            out[segment] = parent_rot @ group.local_rotation(q[list(group.q_index)])
        return out

    def joint_angles_to_segments(self, q_rad: np.ndarray) -> dict[str, np.ndarray]:
        """The mocap-world segment orientations (wxyz) that the 14 joint angles imply.

        A segment's frame is its robot link's frame relabelled in mocap axes, so at zero
        joint angles (arms hanging, palms forward) every segment is the identity — the rest
        pose of a BVH skeleton whose arms hang down.
        """
        return {s: matrix_to_quat(robot_to_mocap(r)) for s, r in self.link_rotations(q_rad).items()}

    # ------------------------------------------------------------- inverse
    def _reference_rotations(self, reference_pose_rad: np.ndarray | None) -> dict[str, np.ndarray]:
        if reference_pose_rad is None:
            return self._initial_rot
        key = np.asarray(reference_pose_rad, dtype=np.float64).tobytes()
        cached = self._pose_rot_cache.get(key)
        if cached is None:
            cached = self.link_rotations(np.frombuffer(key))
            self._pose_rot_cache = {key: cached}  # one calibration at a time
        return cached

    def target_rotations(self, segments_wxyz: Mapping[str, np.ndarray], reference_wxyz: Mapping[str, np.ndarray],
                         reference_pose_rad: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """World rotation (robot axes) each robot link should take for the operator's segments.

        Args:
            segments_wxyz: Latest mocap-world orientation per segment, the torso optional.
            reference_wxyz: The calibration frame.
            reference_pose_rad: The robot pose the calibration frame stands for (default: initial).
        """
        base_rot = self._reference_rotations(reference_pose_rad)
        tracked = [s for s in self.groups if s in segments_wxyz and s in reference_wxyz]
        torso = TORSO_SEGMENT in segments_wxyz and TORSO_SEGMENT in reference_wxyz
        now_rot: dict[str, np.ndarray] = {}
        ref_rot: dict[str, np.ndarray] = {}
        if tracked:  # one vectorised conversion for all quaternions
            extra = [segments_wxyz[TORSO_SEGMENT], reference_wxyz[TORSO_SEGMENT]] if torso else []
            mats = quat_to_matrix(np.array([segments_wxyz[s] for s in tracked] + [reference_wxyz[s] for s in tracked]
                                           + extra))
            now_rot = dict(zip(tracked, mats[:len(tracked)], strict=True))
            ref_rot = dict(zip(tracked, mats[len(tracked):2 * len(tracked)], strict=True))
            if torso:  # carry the arms back by the torso's turn since calibration
                back = mats[-1] @ mats[-2].T
                now_rot = {s: back @ r for s, r in now_rot.items()}
        out: dict[str, np.ndarray] = {}
        for segment, group in self.groups.items():
            if segment in now_rot:
                delta = now_rot[segment] @ ref_rot[segment].T
                out[segment] = mocap_to_robot(delta) @ base_rot[segment]
            elif group.parent is None:
                out[segment] = base_rot[segment]
            else:  # follow the parent, keeping the reference pose's angles relative to it
                relative = base_rot[group.parent].T @ base_rot[segment]
                out[segment] = out[group.parent] @ relative
        return out

    def retarget(self, segments_wxyz: Mapping[str, np.ndarray], reference_wxyz: Mapping[str, np.ndarray],
                 q_prev_rad: np.ndarray | None = None, reference_pose_rad: np.ndarray | None = None) -> np.ndarray:
        """14 joint angles (within limits) for the operator's segments.

        Args:
            segments_wxyz: Latest mocap-world orientation per segment (any subset of SEGMENTS,
                plus :data:`TORSO_SEGMENT`).
            reference_wxyz: The calibration frame.
            q_prev_rad: The previous targets; where two Euler solutions exist the nearer one
                is taken. Defaults to the initial pose.
            reference_pose_rad: The robot pose the calibration frame stands for (14 angles,
                e.g. :meth:`calibration_pose_rad`); defaults to the initial pose.
        """
        prev = self.initial_joint_angles_rad if q_prev_rad is None else np.asarray(q_prev_rad, dtype=np.float64)
        targets = self.target_rotations(segments_wxyz, reference_wxyz, reference_pose_rad)
        q = np.empty(N_JOINTS)
        for segment, group in self.groups.items():
            parent_rot = self._torso_rot[segment] if group.parent is None else targets[group.parent]
            idx = list(group.q_index)
            q[idx] = group.angles(parent_rot.T @ targets[segment], prev[idx])
        return q

    # --------------------------------------------------------- calibration
    def calibration_pose_rad(self, pose: str = "initial",
                             bones_mocap: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
        """The 14 joint angles a calibration frame stands for.

        Args:
            pose: ``initial`` (the robot's initial pose), ``tpose`` (upper arms out sideways,
                elbows straight, palms down), ``apose`` (the same, upper arms 45° down) or
                ``measured`` (from ``bones_mocap``).
            bones_mocap: For ``measured``: per segment (``LeftArm``, ``LeftForeArm``, ...) the
                direction of its bone in the mocap world at the calibration frame, upper arm
                shoulder -> elbow, forearm elbow -> wrist. An arm without its upper-arm bone
                keeps the initial pose; without the forearm's, the elbow is taken straight.

        Raises:
            ValueError: An unknown pose.
        """
        if pose not in CALIBRATION_POSES:
            raise ValueError(f"unknown calibration pose {pose!r}; expected one of {', '.join(CALIBRATION_POSES)}")
        q = self.initial_joint_angles_rad.copy()
        if pose == "initial":
            return q
        if pose in ("tpose", "apose"):
            down = 0.0 if pose == "tpose" else math.pi / 4
            out = np.array([math.cos(down), -math.sin(down), 0.0])  # mocap: operator's left +x, y up
            bones_mocap = {"LeftArm": out, "LeftForeArm": out,
                           "RightArm": out * [-1, 1, 1], "RightForeArm": out * [-1, 1, 1]}
        for side_index, prefix in enumerate(("Left", "Right")):
            upper = (bones_mocap or {}).get(f"{prefix}Arm")
            if upper is None:
                continue
            fore = (bones_mocap or {}).get(f"{prefix}ForeArm", upper)
            arm = _arm_angles_from_bones(self._torso_rot[f"{prefix}Arm"], MOCAP_TO_ROBOT @ np.asarray(upper, float),
                                         MOCAP_TO_ROBOT @ np.asarray(fore, float), mirror=side_index == 1)
            if pose in ("tpose", "apose"):
                arm[4] = -math.pi / 2  # palms down: the forearm turned a quarter about its length
            idx = list(range(side_index * N_ARM_JOINTS, (side_index + 1) * N_ARM_JOINTS))
            q[idx] = arm
        return np.clip(q, self.joint_limits_rad[:, 0], self.joint_limits_rad[:, 1])


# The elbow bends the forearm toward the upper arm's +y; below this bend the plane the two
# bones span (which sets the upper arm's twist) is too ill-defined to measure.
_MIN_BEND_FOR_TWIST_RAD = math.radians(15.0)


def _arm_angles_from_bones(torso_rot: np.ndarray, upper_robot: np.ndarray, fore_robot: np.ndarray,
                           mirror: bool) -> np.ndarray:
    """j1..j7 of one arm whose upper arm and forearm point along the given robot-world directions.

    At zero angles both links hang along the torso's -z; j1 turns about x, j2 about y (the
    right arm's about -y, so the right arm is solved as the mirror image in x), j3 about the
    upper arm, j4 bends the forearm toward the upper arm's +y. Wrist and forearm twist: 0.
    """
    flip = np.diag([-1.0, 1.0, 1.0]) if mirror else np.eye(3)
    u = flip @ torso_rot.T @ upper_robot
    f = flip @ torso_rot.T @ fore_robot
    u, f = u / np.linalg.norm(u), f / np.linalg.norm(f)
    j2 = math.asin(float(np.clip(-u[0], -1.0, 1.0)))
    # straight out sideways, j1 is undefined (it turns the arm about its own length): take 0
    j1 = math.atan2(float(u[1]), float(-u[2])) if math.hypot(u[1], u[2]) > 1e-6 else 0.0
    j4 = math.acos(float(np.clip(u @ f, -1.0, 1.0)))
    j3 = 0.0
    if math.sin(j4) > math.sin(_MIN_BEND_FOR_TWIST_RAD):
        w = (f - math.cos(j4) * u) / math.sin(j4)  # where the upper arm's +y must point
        p = axis_rotation(np.array([1.0, 0.0, 0.0]), j1) @ axis_rotation(np.array([0.0, 1.0, 0.0]), j2)
        local = p.T @ w
        j3 = math.atan2(-float(local[0]), float(local[1]))
    return np.array([j1, j2, j3, j4, 0.0, 0.0, 0.0])


@functools.cache
def default_retargeter() -> Retargeter:
    """A retargeter for the shipped robot model and its initial pose (built once)."""
    from studio.sim.world import INITIAL_JOINT_ANGLES_RAD, model_path

    return Retargeter(mujoco.MjModel.from_xml_path(model_path()), INITIAL_JOINT_ANGLES_RAD)


def joint_angles_to_segments(q_rad: np.ndarray, retargeter: Retargeter | None = None) -> dict[str, np.ndarray]:
    """The mocap-world orientation (wxyz) of each segment implied by 14 joint angles.

    Args:
        q_rad: Left j1..j7 then right j1..j7, radians.
        retargeter: Defaults to the shipped robot model.
    """
    return (retargeter or default_retargeter()).joint_angles_to_segments(q_rad)


def segments_to_joint_angles(segments_wxyz: Mapping[str, np.ndarray], reference_wxyz: Mapping[str, np.ndarray],
                             q_prev_rad: np.ndarray | None = None,
                             retargeter: Retargeter | None = None) -> np.ndarray:
    """14 joint angles for mocap-world segment orientations calibrated against ``reference_wxyz``."""
    return (retargeter or default_retargeter()).retarget(segments_wxyz, reference_wxyz, q_prev_rad)
