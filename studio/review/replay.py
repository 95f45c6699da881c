"""Replaying a recorded episode: the pose of every geom of the world's model at every step.

Nothing is simulated. The robot's geoms come from forward kinematics of the 14 recorded joint
angles on a model built as the live :class:`~studio.sim.world.World` builds its own (same
geoms, same indices, the bed at the episode's height); the mannequin's geoms from its recorded
body poses (``/mannequin/transforms``) composed with each geom's offset in its body. A file
recorded before that channel shows the mannequin where a reset at the episode's bed height
and placement lays it. The arrays are what the live 3D view turns into meshes
(``data.geom_xpos`` / ``data.geom_xmat``), so a view shows a replay as it shows the live scene.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

import studio  # noqa: F401  (MUJOCO_GL)
import mujoco

from studio.recording.metadata import EpisodeMetadata
from studio.recording.reader import EpisodeData
from studio.review.exceptions import ReplayError
from studio.sim.mannequin import quat_mul, quat_to_mat
from studio.sim.types import JOINT_NAMES, MannequinPoses
from studio.sim.world import (MannequinPlacement, World, WorldConfig, arm_joint_addresses, build_model,
                              mannequin_body_ids)


class ReplayKinematics:
    """Poses the world's geoms for recorded steps; owns its own model and data (no renderer).

    Not thread-safe: one user at a time (build one per thread).

    Args:
        bed_height_cm: The episode's bed height (54-73 cm).
        placement: The episode's mannequin placement (where a reset lays it, for files
            without recorded body poses).
        joint_names: Order of the 14 joint angles handed in (the episode's ``joint_names``).

    Raises:
        InvalidSetting: The bed height is out of range.
        ReplayError: A joint name the model does not have.
    """

    def __init__(self, bed_height_cm: float, placement: MannequinPlacement | None = None,
                 joint_names: Sequence[str] = JOINT_NAMES) -> None:
        self.model = build_model(bed_height_cm)
        self.data = mujoco.MjData(self.model)
        self.bed_height_cm = float(bed_height_cm)
        self.placement = placement or MannequinPlacement()
        m = self.model
        try:
            self._arm_qpos, _ = arm_joint_addresses(m, tuple(joint_names))
        except KeyError as exc:
            raise ReplayError(f"the recorded joints {tuple(joint_names)} are not the model's ({exc})") from exc
        bodies = mannequin_body_ids(m)
        self.mannequin_bodies: tuple[str, ...] = tuple(m.body(int(i)).name for i in bodies)
        row_of_body = {int(b): k for k, b in enumerate(bodies)}
        self._mannequin_geoms = np.array([g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in row_of_body], dtype=int)
        self._geom_body_row = np.array([row_of_body[int(m.geom_bodyid[g])] for g in self._mannequin_geoms], dtype=int)
        self._geom_pos = m.geom_pos[self._mannequin_geoms].copy()
        self._geom_quat = m.geom_quat[self._mannequin_geoms].copy()
        self._resting: MannequinPoses | None = None

    @classmethod
    def for_episode(cls, metadata: EpisodeMetadata) -> "ReplayKinematics":
        """Kinematics for an episode's bed height, placement and joint order."""
        placement = MannequinPlacement(metadata.placement_dx_m, metadata.placement_dy_m, metadata.placement_dyaw_rad)
        return cls(metadata.bed_height_cm, placement, metadata.joint_names)

    @property
    def ngeom(self) -> int:
        return int(self.model.ngeom)

    @property
    def mannequin_geoms(self) -> np.ndarray:
        """Indices of the geoms carried by the mannequin's bodies."""
        return self._mannequin_geoms.copy()

    def resting_mannequin(self) -> MannequinPoses:
        """Where a reset at this bed height and placement lays the mannequin (simulated once, ~20 ms)."""
        if self._resting is None:
            world = World(WorldConfig(bed_height_cm=self.bed_height_cm, render=False))
            try:
                world.reset(placement=self.placement)
                self._resting = world.mannequin_poses()
            finally:
                world.close()
        return self._resting

    # ------------------------------------------------------------------ poses
    def geom_poses(self, joint_angles_rad: np.ndarray, mannequin_positions_m: np.ndarray | None = None,
                   mannequin_wxyz: np.ndarray | None = None,
                   bodies: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Every geom's world pose at one step.

        Args:
            joint_angles_rad: [14] joint angles, in the ``joint_names`` order.
            mannequin_positions_m: [B, 3] body origins, or None for the resting mannequin.
            mannequin_wxyz: [B, 4] body orientations (w, x, y, z), or None.
            bodies: Names of the B bodies (default: :attr:`mannequin_bodies`).

        Returns:
            ``(geom_xpos [ngeom, 3], geom_xmat [ngeom, 9])``, float64, indexed as the live model's geoms.
        """
        self._pose_robot(joint_angles_rad)
        xpos, xmat = self.data.geom_xpos.copy(), self.data.geom_xmat.copy()
        positions, wxyz = self._mannequin_rows(mannequin_positions_m, mannequin_wxyz, bodies, steps=None)
        gpos, gmat = self._mannequin_geom_poses(positions[None], wxyz[None])
        xpos[self._mannequin_geoms], xmat[self._mannequin_geoms] = gpos[0], gmat[0]
        return xpos, xmat

    def site_positions_m(self, joint_angles_rad: np.ndarray, site: str) -> np.ndarray:
        """[T, 3] world position of a robot site (e.g. ``left_palm_site``) for [T, 14] joint angles."""
        try:
            site_id = self.model.site(site).id
        except KeyError as exc:
            raise ReplayError(f"the model has no site {site!r}") from exc
        angles = np.asarray(joint_angles_rad, dtype=np.float64)
        out = np.empty((len(angles), 3))
        for t, q in enumerate(angles):
            self._pose_robot(q)
            out[t] = self.data.site_xpos[site_id]
        return out

    def replay(self, data: EpisodeData) -> "Replay":
        """Every recorded step's geom poses (see :func:`episode_replay`)."""
        steps = data.steps
        xpos = np.empty((steps, self.ngeom, 3), np.float32)
        xmat = np.empty((steps, self.ngeom, 9), np.float32)
        for t in range(steps):
            self._pose_robot(data.joint_angles_rad[t])
            xpos[t] = self.data.geom_xpos
            xmat[t] = self.data.geom_xmat
        recorded = data.mannequin_positions_m is not None and data.mannequin_wxyz is not None
        if steps:
            positions, wxyz = self._mannequin_rows(data.mannequin_positions_m, data.mannequin_wxyz,
                                                   data.mannequin_bodies, steps=steps)
            xpos[:, self._mannequin_geoms], xmat[:, self._mannequin_geoms] = self._mannequin_geom_poses(positions, wxyz)
        for array in (xpos, xmat):
            array.flags.writeable = False
        return Replay(step=data.step.copy(), time_s=data.time_s.copy(), geom_xpos=xpos, geom_xmat=xmat,
                      mannequin_recorded=recorded, bed_height_cm=self.bed_height_cm)

    def _pose_robot(self, joint_angles_rad: np.ndarray) -> None:
        q = np.asarray(joint_angles_rad, dtype=np.float64)
        if q.shape != (len(self._arm_qpos),) or not np.all(np.isfinite(q)):
            raise ReplayError(f"expected {len(self._arm_qpos)} finite joint angles, got shape {q.shape}")
        self.data.qpos[self._arm_qpos] = q
        mujoco.mj_kinematics(self.model, self.data)

    def _mannequin_rows(self, positions_m: np.ndarray | None, wxyz: np.ndarray | None, bodies: Sequence[str] | None,
                        steps: int | None) -> tuple[np.ndarray, np.ndarray]:
        """Body poses in :attr:`mannequin_bodies` order ([B, ...] or [T, B, ...] as given); the
        resting mannequin where none are given."""
        if positions_m is None or wxyz is None:
            rest = self.resting_mannequin()
            if steps is None:
                return rest.positions_m, rest.wxyz
            return (np.broadcast_to(rest.positions_m, (steps,) + rest.positions_m.shape),
                    np.broadcast_to(rest.wxyz, (steps,) + rest.wxyz.shape))
        positions_m, wxyz = np.asarray(positions_m, dtype=np.float64), np.asarray(wxyz, dtype=np.float64)
        names = tuple(bodies) if bodies is not None else self.mannequin_bodies
        if positions_m.shape[-2:] != (len(names), 3) or wxyz.shape[-2:] != (len(names), 4):
            raise ReplayError(f"expected mannequin poses [.., {len(names)}, 3] and [.., {len(names)}, 4], "
                              f"got {positions_m.shape} and {wxyz.shape}")
        missing = sorted(set(self.mannequin_bodies) - set(names))
        if missing:
            raise ReplayError(f"the recorded mannequin poses lack the bodies {missing}")
        order = [names.index(b) for b in self.mannequin_bodies]
        return positions_m[..., order, :], wxyz[..., order, :]

    def _mannequin_geom_poses(self, positions_m: np.ndarray, wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[T, G, 3] and [T, G, 9] poses of the mannequin's geoms from [T, B, 3] / [T, B, 4] body poses:
        geom pose = body pose ∘ the geom's offset in its body (``geom_pos``, ``geom_quat``)."""
        body_pos = positions_m[:, self._geom_body_row]
        body_quat = wxyz[:, self._geom_body_row]
        geom_pos = body_pos + np.einsum("tgij,gj->tgi", quat_to_mat(body_quat), self._geom_pos)
        geom_mat = quat_to_mat(quat_mul(body_quat, self._geom_quat))
        return geom_pos, geom_mat.reshape(*geom_mat.shape[:-2], 9)


@dataclass(frozen=True)
class Replay:
    """The geom poses of every step of an episode, computed up front so a view only indexes.

    Attributes:
        step: [T] control step numbers (row ``t`` is ``data.step[t]``).
        time_s: [T] episode time.
        geom_xpos: [T, ngeom, 3] float32 geom positions in the world frame, the model's geom order.
        geom_xmat: [T, ngeom, 9] float32 geom rotation matrices, row-major (as ``MjData.geom_xmat``).
        mannequin_recorded: False for a file without body poses: the mannequin rests throughout.
        bed_height_cm: The bed height the poses were made for.
    """

    step: np.ndarray
    time_s: np.ndarray
    geom_xpos: np.ndarray
    geom_xmat: np.ndarray
    mannequin_recorded: bool
    bed_height_cm: float

    @property
    def steps(self) -> int:
        return int(self.step.shape[0])

    def frame(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        """``(geom_xpos [ngeom, 3], geom_xmat [ngeom, 9])`` of one row (read-only views)."""
        if not 0 <= row < self.steps:
            raise ReplayError(f"step row {row} is not in the replay (rows 0-{self.steps - 1})")
        return self.geom_xpos[row], self.geom_xmat[row]


def episode_replay(data: EpisodeData, kinematics: ReplayKinematics | None = None) -> Replay:
    """The geom poses of every recorded step of ``data`` (about 10 ms for 260 steps).

    Args:
        data: The episode (images are not needed: ``read_episode(path, images=False)``).
        kinematics: Kinematics for its bed height and placement (made from its metadata otherwise).

    Raises:
        ReplayError: The recorded joints or bodies do not fit the model.
    """
    return (kinematics or ReplayKinematics.for_episode(data.metadata)).replay(data)
