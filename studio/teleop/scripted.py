"""The scripted demonstrator: a programmatic operator that does the repositioning task.

Reach in soft mode (left hand down beside the neck to a hover a few centimetres above the
mattress, on down to the slide height, then along the mattress into the gap under the neck;
right hand onto the near knee), switch to hard, lift the upper body along an arc about the hip.
Each hand moves along one smooth path at a speed set by where it is on that path — slower from
just above the hover on, as a careful operator is, and never at rest before the gap — so that
a learned policy can tell from the arm's state how fast to go next. It reads true positions
(``World.truth``) to plan, like a sighted human operator; the learned policy never does.
Timing and path vary with the seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import studio  # noqa: F401
import mujoco

from studio.control.ik import ArmIK, rot_x, rot_y, rot_z
from studio.sim.types import Command, ImpedanceMode, Observation, WorldTruth
from studio.control.source import CommandSource, LiveSourceInfo

EPISODE_STEPS = 260
CONTROL_PERIOD_S = 0.05

# left palm up, fingers across the bed and turned ~11° toward the feet, so the forearm comes in
# from the head side, clear of the shoulder
PALM_UP = rot_z(-0.20) @ rot_x(np.pi / 2)
PALM_DOWN = rot_y(np.pi) @ rot_x(np.pi / 2)  # fingers +y, palm normal -z
_POSTURE = np.array([0.6, 0.5, 0.3, 1.2, 0.3, 0.2, 0.0])
# The slide under the neck is centred in the gap the hand passes through, measured as the
# smallest distance from the left palm/fingers to each body over scripted trials (20 at 56–71 cm):
# height: the palm (its upper surface, palm up) slides this high above the mattress, so the 2.2 cm
# thick hand keeps ~1.2 cm from the mattress below and from the neck above;
SLIDE_HEIGHT_M = 0.0375
# along the body: the descent beside the neck comes down this far from the neck's centre toward
# the head, with the waypoints' random offset along the body halved, and below the corner keeps
# ≥ 1.5 cm from the upper back (torso) (centred on the neck with the full offset: 0.5 cm at
# worst, where a policy a centimetre off brushed it and its wrist torque spiked over 1 N·m);
SLIDE_X_OFFSET_M = -0.014
# the slide in ends only this far toward the head, so the lift that follows keeps ~2 cm from the
# head (ending at the descent's -1.4 cm brought the head to 1.2 cm of the lifting hand, and
# policies touched it at the lift's start); it costs the slide's end ~0.9 cm of room from the
# back (≥ 1.3 cm over 20 trials, `python -m research.demonstrator_clearance`)
UNDER_X_OFFSET_M = -0.005
SLIDE_X_JITTER = 0.5
# on the way down (the palm 8-20 cm over the mattress) the only body near the hand is the upper
# back (the head is 12 cm off), which policies a centimetre off brushed with the mannequin toward
# the head end; so the descent starts (the via point, 30 cm up) 2.5 cm from the neck's centre toward
# the head and rounds its corner above the slide height (the hover) 1 cm further toward the head
# than the slide starts: 4.0-4.2 cm from the back there (median; at least 2.9), against 2.7-2.9
# (1.5) with both at 0 (docs/research/fine-tune-rounds.md, "The descent moved toward the head")
VIA_X_OFFSET_M = -0.025
HOVER_X_OFFSET_M = -0.01
# across the bed: the left hand comes down this far to the side of the neck, then slides in
SIDE_OFFSET_M = 0.27
# the right palm's target this far below the top of the knee: the hand stops on it, and the
# depth is the margin a policy's error in height has before it misses the knee (2.5 cm: policies
# at 56 cm, below the trained beds, stopped 0.2-1.7 cm above it; 4 cm: the knee bears 25 N
# median, 30 N at most in hard mode, against 16 and 19)
KNEE_PRESS_M = 0.04
# the descent beside the neck rounds a corner this far above the slide height
HOVER_M = 0.045
# nominal time of the hover → slide-height leg (it shapes the corner; the speed is set below)
SETTLE_S = 0.8
# each leg of the reach starts this long before the previous one ends (no pauses)
OVERLAP_S = 0.35
# speed along the path: it rises over the first RAMP_IN_M, falls to zero over the last
# RAMP_OUT_M, and is this fraction of the cruising speed from just above the hover on
SLOW_FRACTION = 0.55
RAMP_IN_M = 0.10
RAMP_OUT_M = 0.06


def _quat(rot: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(rot, dtype=np.float64).ravel())
    return q


def _slerp_rot(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """Rotation matrix a fraction ``s`` of the way from quaternion q0 to q1."""
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    theta = np.arccos(min(dot, 1.0))
    if theta < 1e-6:
        q = q1
    else:
        q = (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, q / np.linalg.norm(q))
    return mat.reshape(3, 3)


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def _sum_of_legs(start: np.ndarray, legs, t: float) -> np.ndarray:
    """Position at time ``t`` of a motion made of minimum-jerk legs ``(from, to, t0, t1)``
    that may overlap in time: each adds its displacement ``to − from`` over ``[t0, t1]``."""
    pos = np.asarray(start, dtype=np.float64).copy()
    for a, b, t0, t1 in legs:
        pos = pos + (b - a) * _min_jerk((t - t0) / (t1 - t0))
    return pos


class _PathTiming:
    """A path traversed with a speed that is a function of where the hand is on it.

    ``path(u)`` for ``u`` in ``[0, u_end]`` gives the geometry; the hand then moves along it so
    that its speed depends only on the distance travelled ``s`` — rising from rest over the
    first ``ramp_in_m``, cruising, slowed to ``slow_fraction`` of the cruise from
    ``slow_before_m`` ahead of the point ``path(slow_from_u)`` on, and falling to rest over the
    last ``ramp_out_m`` (the slow-down itself blends in over 3 cm) — and arrives at
    ``duration_s``. Since the speed is a function of position, a policy can read the phase of
    the motion off the arm's state; timed legs with pauses or bursts between them leave it
    guessing.
    """

    def __init__(self, path, u_end: float, duration_s: float, ramp_in_m: float, ramp_out_m: float,
                 slow_from_u: float | None = None, slow_before_m: float = 0.0, slow_fraction: float = 1.0,
                 samples: int = 4000) -> None:
        u = np.linspace(0.0, u_end, samples)
        points = np.array([path(x) for x in u])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        length = s[-1]
        if length <= 0.0:
            raise ValueError("a timed path must have a length: its start and end coincide")
        ramp_in = np.sqrt(np.maximum(s, 1e-6) / ramp_in_m)  # constant acceleration from rest
        ramp_out = np.sqrt(np.maximum(length - s, 1e-6) / ramp_out_m)  # and deceleration to rest
        speed = np.minimum(np.minimum(ramp_in, ramp_out), 1.0)
        if slow_from_u is not None:
            slow_from_m = np.interp(slow_from_u, u, s) - slow_before_m
            blend = np.clip((s - slow_from_m) / 0.03, 0.0, 1.0)
            speed = speed * (1.0 - (1.0 - slow_fraction) * blend * blend * (3.0 - 2.0 * blend))
        # time to cover each sample interval at the mean of its end speeds
        dt = np.diff(s) / np.maximum(0.5 * (speed[1:] + speed[:-1]), 1e-3)
        tau = np.concatenate([[0.0], np.cumsum(dt)])
        self._tau = tau * (duration_s / tau[-1])
        self._u, self._s, self._points = u, s, points

    def distance(self, t: float) -> float:
        """Distance travelled along the path at time ``t``."""
        return float(np.interp(t, self._tau, self._s))

    def distance_at(self, u: float) -> float:
        """Distance travelled when the geometric parameter reaches ``u``."""
        return float(np.interp(u, self._u, self._s))

    def position(self, t: float) -> np.ndarray:
        s = self.distance(t)
        return np.array([np.interp(s, self._s, self._points[:, i]) for i in range(3)])


@dataclass
class DemoPlan:
    """Timings (s) and geometry of one demonstration, drawn from the seed.

    ``t_slide_end`` and ``t_right_press`` are when each hand arrives, and the switch and lift
    times are times; the other reach times only shape the paths (as nominal leg ends: the
    speed along a path comes from :class:`_PathTiming`)."""

    t_left_pre: float
    t_left_down: float
    t_left_low: float
    t_slide_end: float
    t_switch_hard: float
    t_lift_start: float
    t_lift_end: float
    t_right_above: float
    t_right_press: float
    lift_angle_rad: float
    lift_sag_m: float
    slide_depth_m: float
    jitter_m: np.ndarray


class ScriptedDemonstrator(CommandSource):
    """Programmatic operator; one instance per episode.

    Args:
        world: The world whose model (for IK) and truth (for planning) it reads.
        seed: Seeds the natural variation of timing and path.
    """

    name = "scripted"
    live = LiveSourceInfo(operator_driven=False, description="the scripted demonstrator")

    def __init__(self, world, seed: int = 0) -> None:
        self._world = world
        self._rng = np.random.default_rng(seed)
        self._ik = {side: ArmIK(world.model, side) for side in ("left", "right")}
        self.plan = self._draw_plan()
        self._truth: WorldTruth | None = None
        self._q_start = np.zeros(14)
        self._trajectory = np.zeros((1, 14))
        self._waypoints: dict[str, np.ndarray] = {}
        self._left_start_pos = np.zeros(3)
        self._left_start_quat = np.array([1.0, 0, 0, 0])
        self._right_start_pos = np.zeros(3)
        self._right_start_quat = np.array([1.0, 0, 0, 0])
        self.phase = "reach"

    def _draw_plan(self) -> DemoPlan:
        r = self._rng
        scale = r.uniform(0.92, 1.08)
        t_left_down = scale * r.uniform(3.6, 3.9)
        return DemoPlan(
            t_left_pre=scale * r.uniform(2.6, 3.0),
            t_left_down=t_left_down,
            t_left_low=t_left_down + scale * SETTLE_S,
            t_slide_end=scale * r.uniform(6.4, 6.9),
            t_switch_hard=scale * r.uniform(6.0, 6.2),
            t_lift_start=scale * r.uniform(6.3, 6.5),
            t_lift_end=min(12.2, scale * r.uniform(11.0, 11.5)),
            t_right_above=scale * r.uniform(2.4, 2.9),
            t_right_press=scale * r.uniform(4.0, 4.6),
            lift_angle_rad=np.deg2rad(r.uniform(36.0, 42.0)),
            lift_sag_m=r.uniform(0.09, 0.11),
            slide_depth_m=r.uniform(-0.01, 0.01),
            jitter_m=r.uniform(-0.008, 0.008, size=(4, 3)),
        )

    # ------------------------------------------------------------------ plan
    def reset(self, observation: Observation) -> None:
        truth = self._world.truth()
        self._truth = truth
        self._q_start = observation.joint_angles_rad.copy()
        bed_z = truth.bed_height_m
        neck, knee, j = truth.neck_pos_m, truth.knee_near_pos_m, self.plan.jitter_m
        side_y = neck[1] - SIDE_OFFSET_M
        slide_x, under_x = neck[0] + SLIDE_X_OFFSET_M, neck[0] + UNDER_X_OFFSET_M
        self._waypoints = {
            "left_via": np.array([neck[0] + VIA_X_OFFSET_M, side_y - 0.06, bed_z + 0.30]) + j[0],
            "left_pre": np.array([slide_x + SLIDE_X_JITTER * j[1, 0], side_y + j[1, 1], bed_z + SLIDE_HEIGHT_M]),
            "left_under": np.array([under_x + SLIDE_X_JITTER * j[2, 0], neck[1] + self.plan.slide_depth_m,
                                    bed_z + SLIDE_HEIGHT_M]),
            "right_above": np.array([knee[0], knee[1] - 0.02, knee[2] + 0.20]) + j[3],
            "right_press": np.array([knee[0], knee[1] - 0.02, knee[2] + 0.065 - KNEE_PRESS_M]) + j[3] * [1, 1, 0],
        }
        ql, qr = self._q_start[:7], self._q_start[7:]
        self._left_start_pos, left_start_rot = self._ik["left"].forward(ql)
        self._left_start_quat = _quat(left_start_rot)
        self._right_start_pos, right_start_rot = self._ik["right"].forward(qr)
        self._right_start_quat = _quat(right_start_rot)
        self._time_paths()
        self._plan_trajectory()

    def _left_legs(self, u: float) -> np.ndarray:
        """Geometry of the reach: overlapping minimum-jerk sub-movements (start → via →
        hover → slide height → under the neck) summed, which rounds every corner."""
        p, w = self.plan, self._waypoints
        hover = w["left_pre"] + np.array([HOVER_X_OFFSET_M, 0.0, HOVER_M])
        legs = ((self._left_start_pos, w["left_via"], 0.0, p.t_left_pre),
                (w["left_via"], hover, p.t_left_pre - OVERLAP_S, p.t_left_down),
                (hover, w["left_pre"], p.t_left_down - OVERLAP_S, p.t_left_low),
                (w["left_pre"], w["left_under"], p.t_left_low - OVERLAP_S, p.t_slide_end))
        return _sum_of_legs(self._left_start_pos, legs, u)

    def _right_legs(self, u: float) -> np.ndarray:
        p, w = self.plan, self._waypoints
        legs = ((self._right_start_pos, w["right_above"], 0.0, p.t_right_above),
                (w["right_above"], w["right_press"], p.t_right_above - OVERLAP_S, p.t_right_press))
        return _sum_of_legs(self._right_start_pos, legs, u)

    def _time_paths(self) -> None:
        """Traverse each hand's path with a speed set by the position on it (see
        :class:`_PathTiming`): slower from just above the hover to the end of the slide."""
        p = self.plan
        self._left_timing = _PathTiming(self._left_legs, p.t_slide_end, p.t_slide_end, RAMP_IN_M, RAMP_OUT_M,
                                        slow_from_u=p.t_left_down, slow_before_m=0.05, slow_fraction=SLOW_FRACTION)
        self._left_turned_m = self._left_timing.distance_at(p.t_left_pre - OVERLAP_S)
        self._right_timing = _PathTiming(self._right_legs, p.t_right_press, p.t_right_press, RAMP_IN_M, RAMP_OUT_M)
        self._right_turned_m = self._right_timing.distance_at(p.t_right_above - OVERLAP_S)

    def _left(self, t: float, q_prev: np.ndarray) -> np.ndarray:
        p, w = self.plan, self._waypoints
        turned = _min_jerk(self._left_timing.distance(t) / self._left_turned_m)
        rot = _slerp_rot(self._left_start_quat, _quat(PALM_UP), turned)
        target = self._left_timing.position(t)
        if t > p.t_lift_start:
            # lift: carry the neck along an arc about the hip, aiming above it by the expected
            # sag; added to the reach so the two blend where they overlap
            s = _min_jerk((t - p.t_lift_start) / (p.t_lift_end - p.t_lift_start))
            hip = self._truth.hip_pos_m
            rel = w["left_under"] - hip
            angle = p.lift_angle_rad * s
            c, sn = np.cos(angle), np.sin(angle)
            rel_rot = np.array([rel[0] * c + rel[2] * sn, rel[1], -rel[0] * sn + rel[2] * c])
            target = target + (rel_rot - rel) + np.array([0.0, 0.0, p.lift_sag_m * s])
        return self._ik["left"].solve(target, rot, q_prev, q_posture=_POSTURE, iterations=20).joint_angles_rad

    def _right(self, t: float, q_prev: np.ndarray) -> np.ndarray:
        turned = _min_jerk(self._right_timing.distance(t) / self._right_turned_m)
        rot = _slerp_rot(self._right_start_quat, _quat(PALM_DOWN), turned)
        target = self._right_timing.position(t)
        return self._ik["right"].solve(target, rot, q_prev, q_posture=_POSTURE, iterations=20).joint_angles_rad

    def _plan_trajectory(self) -> None:
        """Solve the whole motion once, on the 20 Hz grid: the operator plans, then executes."""
        q = self._q_start.copy()
        rows = []
        for k in range(EPISODE_STEPS + 1):
            t = (k + 1) * CONTROL_PERIOD_S  # each command is where the step ends
            q = np.concatenate([self._left(t, q[:7]), self._right(t, q[7:])])
            rows.append(q)
        self._trajectory = np.asarray(rows)

    # ---------------------------------------------------------------- source
    def command(self, observation: Observation) -> Command:
        if self._truth is None:
            self.reset(observation)
        k = min(int(round(observation.time_s / CONTROL_PERIOD_S)), len(self._trajectory) - 1)
        t = (k + 1) * CONTROL_PERIOD_S
        hard = t >= self.plan.t_switch_hard
        self.phase = "lift" if t >= self.plan.t_lift_start else "reach"
        return Command.from_array(self._trajectory[k], ImpedanceMode.HARD if hard else ImpedanceMode.SOFT, self.name)

    def done(self, observation: Observation) -> bool:
        return observation.step >= EPISODE_STEPS
