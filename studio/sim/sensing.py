"""Sensing: which robot part touches which mannequin part, and the two eye cameras."""

from __future__ import annotations

import numpy as np

import studio  # noqa: F401  (MUJOCO_GL)
import mujoco

from studio.sim.types import ContactReading

_ROBOT_PARTS = {
    "left_palm": "left_hand", "left_fingers": "left_hand",
    "left_forearm_geom": "left_forearm", "left_upper_arm_geom": "left_upper_arm",
    "right_palm": "right_hand", "right_fingers": "right_hand",
    "right_forearm_geom": "right_forearm", "right_upper_arm_geom": "right_upper_arm",
}
_OTHER_PARTS = {
    "head": "head", "neck": "neck", "torso": "back",
    "left_arm": "arm", "right_arm": "arm", "left_lower_arm": "arm", "right_lower_arm": "arm", "pelvis": "pelvis",
    "thigh_l": "thigh", "thigh_r": "thigh", "shin_l": "shin", "shin_r": "shin",
    "foot_l": "foot", "foot_r": "foot",
    "mattress": "bed", "rail_post_a": "rail", "rail_post_b": "rail", "rail_bar": "rail",
}
# A touch on a thigh or shin within this distance of the knee joint counts as the knee.
KNEE_RADIUS_M = 0.14


class ContactSensor:
    """Collects robot contacts over the slices of a control step (largest force per pair)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self._model = model
        n = model.ngeom
        self._robot = np.full(n, -1)
        self._other = np.full(n, -1)
        self._robot_names = sorted(set(_ROBOT_PARTS.values()))
        self._other_names = sorted(set(_OTHER_PARTS.values()) | {"knee"})
        for geom, part in _ROBOT_PARTS.items():
            self._robot[model.geom(geom).id] = self._robot_names.index(part)
        for geom, part in _OTHER_PARTS.items():
            self._other[model.geom(geom).id] = self._other_names.index(part)
        self._knee_bodies = (model.body("mannequin_shin_l").id, model.body("mannequin_shin_r").id)
        self._knee_part = self._other_names.index("knee")
        self._is_leg = np.zeros(len(self._other_names) + 1, dtype=bool)
        self._is_leg[[self._other_names.index("thigh"), self._other_names.index("shin")]] = True
        self._seen: dict[tuple[int, int], float] = {}

    def clear(self) -> None:
        self._seen = {}

    def sample(self, data: mujoco.MjData) -> None:
        ncon = data.ncon
        if ncon == 0:
            return
        con = data.contact
        g1, g2 = con.geom1[:ncon], con.geom2[:ncon]
        r1, r2 = self._robot[g1], self._robot[g2]
        # robot contacts that are active constraints (efc_address < 0: inactive, no force)
        hits = np.nonzero(((r1 >= 0) | (r2 >= 0)) & (con.efc_address[:ncon] >= 0))[0]
        if hits.size == 0:
            return
        first = r1[hits] >= 0
        robot = np.where(first, r1[hits], r2[hits])
        other = np.where(first, self._other[g2[hits]], self._other[g1[hits]])
        # elliptic cones: the first constraint row of a contact is its normal force
        force = np.abs(data.efc_force[con.efc_address[hits]])
        legs = self._is_leg[other]  # index -1 (not a part) lands on the trailing False
        if legs.any():
            pos = con.pos[hits[legs]]
            knees = data.xpos[list(self._knee_bodies)]
            near = np.min(np.linalg.norm(pos[:, None, :] - knees[None, :, :], axis=2), axis=1) < KNEE_RADIUS_M
            other[np.nonzero(legs)[0][near]] = self._knee_part
        seen = self._seen
        for r, o, f in zip(robot.tolist(), other.tolist(), force.tolist()):
            if o >= 0 and f > seen.get((r, o), -1.0):
                seen[(r, o)] = f

    def take(self) -> tuple[ContactReading, ...]:
        out = tuple(ContactReading(self._robot_names[r], self._other_names[o], f)
                    for (r, o), f in sorted(self._seen.items()))
        self._seen = {}
        return out


class EyeCameras:
    """Headless renders of the left and right eye cameras (EGL, no shadows/reflections/MSAA)."""

    def __init__(self, model: mujoco.MjModel, size: int = 64) -> None:
        self._renderer = mujoco.Renderer(model, size, size)
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        self._cams = (model.camera("left_eye").id, model.camera("right_eye").id)

    def render_one(self, data: mujoco.MjData, camera: int) -> np.ndarray:
        self._renderer.update_scene(data, camera=camera)
        return self._renderer.render().copy()

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        return self.render_one(data, self._cams[0]), self.render_one(data, self._cams[1])

    def close(self) -> None:
        self._renderer.close()
