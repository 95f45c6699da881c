"""The world: one object owns MjModel/MjData and is the only way in.

Every source talks to the simulation through :meth:`World.step` (one 50 ms control step,
20 Hz, for the demonstrator, policies, evaluation and recording) or :meth:`World.advance`
(a short slice of at most 10 ms for live teleoperation) followed by :meth:`World.observe`.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from importlib import resources

import numpy as np

import studio  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
import mujoco

from studio.sim.exceptions import InvalidCommand, InvalidSetting
from studio.sim.impedance import MAX_COMMAND_RATE_RAD_S, ImpedanceController
from studio.sim.mannequin import neck_centre_m, torso_pitch_rad
from studio.sim.sensing import ContactSensor, EyeCameras
from studio.sim.types import JOINT_NAMES, N_JOINTS, Command, ImpedanceMode, MannequinPoses, Observation, WorldTruth

CONTROL_PERIOD_S = 0.05
SLICE_S = 0.01
BED_HEIGHT_RANGE_CM = (54.0, 73.0)
DEFAULT_BED_HEIGHT_CM = 65.0

# Mannequin pelvis rest position in the bed frame (x along the bed, y toward the far side),
# and the gap between pelvis centre and mattress top.
_PELVIS_XY_M = np.array([0.05, 0.24])
_PELVIS_ABOVE_MATTRESS_M = 0.093

# "Arms raised above the caregiving target": the pose every episode starts from.
INITIAL_JOINT_ANGLES_RAD = np.array(
    [-0.15, 0.15, 0.0, 2.45, 0.0, 0.0, 0.0,
     -0.15, 0.15, 0.0, 2.45, 0.0, 0.0, 0.0]
)


def arm_joint_addresses(model: mujoco.MjModel, joint_names: tuple[str, ...] = JOINT_NAMES) -> tuple[np.ndarray, np.ndarray]:
    """The arm joints' qpos and dof addresses in ``model``, in ``joint_names`` order."""
    ids = [model.joint(n).id for n in joint_names]
    return np.array([model.jnt_qposadr[i] for i in ids]), np.array([model.jnt_dofadr[i] for i in ids])


def model_path() -> str:
    return str(resources.files("studio.sim").joinpath("assets/repositioning.xml"))


def build_model(bed_height_cm: float = DEFAULT_BED_HEIGHT_CM) -> mujoco.MjModel:
    """The world's model with the mattress top at ``bed_height_cm``: what :class:`World` simulates
    and what a replay of a recorded episode poses (same geoms, same indices)."""
    model = mujoco.MjModel.from_xml_path(model_path())
    place_bed(model, bed_height_cm)
    return model


def place_bed(model: mujoco.MjModel, bed_height_cm: float) -> None:
    """Move the bed so the mattress top is ``bed_height_cm`` above the floor (the only run-time
    change to the model's geometry)."""
    model.body_pos[model.body("bed").id, 2] = check_bed_height(bed_height_cm) / 100.0


def mannequin_body_ids(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the mannequin's bodies (``mannequin_*``), in model order."""
    return np.array([i for i in range(model.nbody) if model.body(i).name.startswith("mannequin_")], dtype=int)


#: "lay the mannequin down again": its displacement along and across the bed is drawn in ±this
PLACEMENT_XY_M = 0.03
#: the widest displacement the scripted demonstrator is checked to do the task at
#: (tests/test_demonstrator.py, every corner)
MAX_PLACEMENT_XY_M = 0.05


@dataclass(frozen=True)
class MannequinPlacement:
    """Displacement of the mannequin from its nominal pose on the bed."""

    dx_m: float = 0.0
    dy_m: float = 0.0
    dyaw_rad: float = 0.0

    @classmethod
    def sample(cls, seed: int, xy_m: float = PLACEMENT_XY_M, yaw_rad: float = float(np.deg2rad(3.0))) -> "MannequinPlacement":
        """A seeded "lay the mannequin down again" displacement: ±3 cm, ±3° by default."""
        rng = np.random.default_rng(seed)
        dx, dy = rng.uniform(-xy_m, xy_m, size=2)
        return cls(dx_m=float(dx), dy_m=float(dy), dyaw_rad=float(rng.uniform(-yaw_rad, yaw_rad)))


class WorldConfig:
    """Settings of a world instance.

    Args:
        bed_height_cm: Mattress top above the floor, 54-73 cm.
        render: Render the two eye cameras into every observation.
        image_size: Eye image side in pixels (64 for the policy).
    """

    def __init__(self, bed_height_cm: float = DEFAULT_BED_HEIGHT_CM, render: bool = True, image_size: int = 64):
        check_bed_height(bed_height_cm)
        self.bed_height_cm = float(bed_height_cm)
        self.render = render
        self.image_size = image_size


def check_bed_height(bed_height_cm: float) -> float:
    lo, hi = BED_HEIGHT_RANGE_CM
    if not np.isfinite(bed_height_cm) or not lo <= bed_height_cm <= hi:
        raise InvalidSetting(f"bed height must be within {lo:g}-{hi:g} cm, got {bed_height_cm}")
    return float(bed_height_cm)


class World:
    """The simulated caregiving world and its one stepping API.

    ``lock`` guards the simulation for callers on several threads (the live server);
    single-threaded users (demo, eval) need not take it.
    """

    def __init__(self, config: WorldConfig | None = None) -> None:
        self.config = config or WorldConfig()
        self.model = build_model(self.config.bed_height_cm)
        self.data = mujoco.MjData(self.model)
        self.lock = threading.RLock()
        self.controller = ImpedanceController(self.model)
        m = self.model
        self._arm_qpos, self._arm_dof = arm_joint_addresses(m)
        self.joint_limits_rad = np.array([m.jnt_range[m.joint(n).id] for n in JOINT_NAMES])
        self._pelvis_qpos = m.jnt_qposadr[m.joint("mannequin_root").id]
        self._ids = {n: m.body(n).id for n in ("mannequin_pelvis", "mannequin_torso", "mannequin_neck",
                                              "mannequin_head", "mannequin_shin_l", "mannequin_shin_r")}
        self._hip_joint = m.joint("mannequin_hip").id
        ids = mannequin_body_ids(m)
        self.mannequin_bodies: tuple[str, ...] = tuple(m.body(i).name for i in ids)
        # a slice where the bodies are contiguous (they are): half the cost of an index array
        self._mannequin = slice(ids[0], ids[-1] + 1) if np.array_equal(ids, np.arange(ids[0], ids[-1] + 1)) else ids
        # forward kinematics of the state now, apart from ``data`` (whose poses lag by one physics step)
        self._kinematics = mujoco.MjData(m)
        self._palm_sites = (m.site("left_palm_site").id, m.site("right_palm_site").id)
        self.contacts = ContactSensor(m)
        self.cameras = EyeCameras(m, self.config.image_size) if self.config.render else None
        self.step_index = 0
        self._target = INITIAL_JOINT_ANGLES_RAD.copy()
        self._torque_sum = np.zeros(N_JOINTS)
        self._torque_samples = 0
        self._pelvis_start_xy = np.zeros(2)
        self.bed_height_cm = self.config.bed_height_cm
        self.reset()

    # ----------------------------------------------------------------- setup
    def reset(self, bed_height_cm: float | None = None, placement: MannequinPlacement | None = None) -> Observation:
        """Put the robot in its initial pose and the mannequin at rest on the bed; return the first observation."""
        if bed_height_cm is not None:
            self.bed_height_cm = check_bed_height(bed_height_cm)
        placement = placement or MannequinPlacement()
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        bed_z = self.bed_height_cm / 100.0
        place_bed(m, self.bed_height_cm)
        a = self._pelvis_qpos
        d.qpos[a:a + 3] = (_PELVIS_XY_M[0] + placement.dx_m, _PELVIS_XY_M[1] + placement.dy_m,
                           bed_z + _PELVIS_ABOVE_MATTRESS_M)
        half = 0.5 * placement.dyaw_rad
        d.qpos[a + 3:a + 7] = (np.cos(half), 0.0, 0.0, np.sin(half))
        d.qpos[self._arm_qpos] = INITIAL_JOINT_ANGLES_RAD
        self._target = INITIAL_JOINT_ANGLES_RAD.copy()
        d.ctrl[:N_JOINTS] = self._target
        self.controller.set_mode(ImpedanceMode.SOFT)
        mujoco.mj_forward(m, d)
        # let the mannequin settle onto the mattress before time zero
        mujoco.mj_step(m, d, 200)
        d.time = 0.0
        self._pelvis_start_xy = d.qpos[a:a + 2].copy()
        self.step_index = 0
        self._torque_sum[:] = 0.0
        self._torque_samples = 0
        self.contacts.clear()
        return self.observe()

    def set_bed_height(self, bed_height_cm: float) -> Observation:
        """Change the bed height; the scene is reset so the mannequin lies on the new mattress."""
        return self.reset(bed_height_cm=bed_height_cm)

    # --------------------------------------------------------------- stepping
    @property
    def time_s(self) -> float:
        return float(self.data.time)

    @property
    def mode(self) -> ImpedanceMode:
        return self.controller.mode

    @property
    def joint_targets_rad(self) -> np.ndarray:
        return self._target.copy()

    def _validated(self, command: Command) -> np.ndarray:
        if not isinstance(command, Command):
            raise InvalidCommand(f"expected a Command, got {type(command).__name__}")
        q = command.as_array()
        if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
            raise InvalidCommand("command must hold 14 finite joint targets")
        return np.clip(q, self.joint_limits_rad[:, 0], self.joint_limits_rad[:, 1])

    def _run_slice(self, target: np.ndarray, duration_s: float) -> None:
        max_delta = MAX_COMMAND_RATE_RAD_S * duration_s
        self._target = self._target + np.clip(target - self._target, -max_delta, max_delta)
        d = self.data
        d.ctrl[:N_JOINTS] = self._target
        n = max(1, int(round(duration_s / self.model.opt.timestep)))
        mujoco.mj_step(self.model, d, n)
        # joint torque sensor: the torque each joint exerts against contacts and limits
        self._torque_sum -= d.qfrc_constraint[self._arm_dof]
        self._torque_samples += 1
        self.contacts.sample(d)

    def advance(self, command: Command, duration_s: float = SLICE_S) -> None:
        """Run one short slice (≤ 10 ms) toward ``command``: the live-teleop rate."""
        if not 0.0 < duration_s <= SLICE_S + 1e-9:
            raise InvalidCommand(f"a slice lasts at most {SLICE_S * 1000:.0f} ms, got {duration_s * 1000:.1f} ms")
        target = self._validated(command)
        if command.impedance_mode != self.controller.mode:
            self.controller.set_mode(command.impedance_mode)
        self._run_slice(target, duration_s)

    def step(self, command: Command) -> Observation:
        """One 50 ms control step: the target moves linearly to ``command`` over five 10 ms slices."""
        target = self._validated(command)
        if command.impedance_mode != self.controller.mode:
            self.controller.set_mode(command.impedance_mode)
        start = self._target.copy()
        n_slices = int(round(CONTROL_PERIOD_S / SLICE_S))
        for k in range(1, n_slices + 1):
            self._run_slice(start + (target - start) * (k / n_slices), SLICE_S)
        return self.finish_step()

    def finish_step(self) -> Observation:
        """Close a control step made of slices: count it and observe (the live loop calls this)."""
        self.step_index += 1
        return self.observe()

    def hold(self) -> Command:
        """A command that keeps the current targets (what every source falls back to)."""
        return Command.from_array(self._target, self.controller.mode, "hold")

    # ---------------------------------------------------------------- sensing
    def observe(self, render: bool | None = None) -> Observation:
        """The sensor readings now; torques are averaged over the slices since the last call."""
        d = self.data
        if self._torque_samples:
            torques = self._torque_sum / self._torque_samples
        else:
            torques = -d.qfrc_constraint[self._arm_dof]
        self._torque_sum = np.zeros(N_JOINTS)
        self._torque_samples = 0
        left = right = None
        if self.cameras is not None and (render is None or render):
            left, right = self.cameras.render(d)
        return Observation(
            step=self.step_index,
            time_s=float(d.time),
            joint_angles_rad=d.qpos[self._arm_qpos].copy(),
            joint_velocities_rad_s=d.qvel[self._arm_dof].copy(),
            joint_torques_nm=np.asarray(torques, dtype=np.float64),
            commanded_angles_rad=self._target.copy(),
            impedance_mode=self.controller.mode,
            left_image=left,
            right_image=right,
            contacts=self.contacts.take(),
        )

    def truth(self) -> WorldTruth:
        """Ground truth for the demonstrator, the success checker and plots."""
        d, ids = self.data, self._ids
        neck = ids["mannequin_neck"]
        a = self._pelvis_qpos
        return WorldTruth(
            bed_height_m=self.bed_height_cm / 100.0,
            neck_pos_m=neck_centre_m(d.xpos[neck], d.xmat[neck]),
            head_pos_m=d.xpos[ids["mannequin_head"]].copy(),
            knee_near_pos_m=d.xpos[ids["mannequin_shin_r"]].copy(),
            hip_pos_m=d.xanchor[self._hip_joint].copy(),
            torso_pitch_rad=float(torso_pitch_rad(d.xmat[ids["mannequin_torso"]])),
            mannequin_shift_m=float(np.linalg.norm(d.qpos[a:a + 2] - self._pelvis_start_xy)),
            left_palm_pos_m=d.site_xpos[self._palm_sites[0]].copy(),
            right_palm_pos_m=d.site_xpos[self._palm_sites[1]].copy(),
        )

    def mannequin_poses(self) -> MannequinPoses:
        """The mannequin's body poses now (copies; call it holding :attr:`lock` when threaded).

        Forward kinematics of the current ``qpos`` on a scratch ``MjData`` (a few µs): after
        ``mj_step``, ``data.xpos`` still holds the poses from before the last integration, while
        the observation's joint angles are the state after it. These poses belong to that state,
        so a replay from recorded joint angles and body poses is exact.
        """
        k = self._kinematics
        k.qpos[:] = self.data.qpos
        mujoco.mj_kinematics(self.model, k)
        ids = self._mannequin
        return MannequinPoses(self.mannequin_bodies, k.xpos[ids].copy(), k.xquat[ids].copy())

    def close(self) -> None:
        if self.cameras is not None:
            self.cameras.close()
            self.cameras = None
