"""What the mannequin's body poses mean to the task: the neck centre and the torso pitch.

One definition, used by :meth:`~studio.sim.world.World.truth` on the live simulation and by
the review's success proposal on recorded body poses, so both judge the same quantities.
Numpy only; every function takes one pose or a stack of them (leading axes broadcast).
"""

from __future__ import annotations

import numpy as np

#: centre of the neck capsule in the ``mannequin_neck`` body frame (the capsule runs 0 to -0.15 m along x)
NECK_CENTRE_IN_NECK_M = np.array([-0.075, 0.0, 0.0])


def _matrices(mat: np.ndarray) -> np.ndarray:
    """[..., 3, 3] from rotation matrices given as [..., 3, 3] or flat [..., 9] (MuJoCo's ``xmat``)."""
    mat = np.asarray(mat)
    return mat.reshape(*mat.shape[:-1], 3, 3) if mat.shape[-1] == 9 else mat


def neck_centre_m(neck_pos_m: np.ndarray, neck_mat: np.ndarray) -> np.ndarray:
    """World position of the neck capsule's centre from the neck body's origin [..., 3] and rotation
    [..., 3, 3] (or flat [..., 9])."""
    return np.asarray(neck_pos_m) + _matrices(neck_mat) @ NECK_CENTRE_IN_NECK_M


def torso_pitch_rad(torso_mat: np.ndarray) -> np.ndarray:
    """Upper-body pitch above supine (0 = lying, + = raised) from the torso body's rotation
    [..., 3, 3] (or flat [..., 9]).

    The torso's x axis points from the hip toward the head; its downward component is the pitch.
    """
    return np.arcsin(np.clip(-_matrices(torso_mat)[..., 2, 0], -1.0, 1.0))


def quat_to_mat(wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] of unit quaternions [..., 4] (w, x, y, z), as MuJoCo's ``mju_quat2Mat``."""
    q = np.asarray(wxyz, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = ww + xx - yy - zz
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = ww - xx + yy - zz
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = ww - xx - yy + zz
    return out


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products ``a ⊗ b`` of quaternions [..., 4] (w, x, y, z); leading axes broadcast."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)
