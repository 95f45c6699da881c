"""The success checker of SPEC §10 (paper §IV-C), as a function over a recorded trajectory.

Phases are found from the motion itself, so the same checker judges the demonstrator, a
learned policy and a human operator:

* **insertion step** ``t_I``: the first step at which the left palm is in the gap under the
  neck (within ``INSERT_X_M`` of the neck centre along the body, between ``INSERT_Y_M``
  across it, and below the neck centre).
* **lift onset** ``t_L``: the first step at or after ``t_I`` where the left wrist (joint 6)
  torque magnitude exceeds ``WRIST_TORQUE_THRESHOLD_NM`` — the hand starts to bear the body.
  Reaching is ``[0, t_L)``, lifting is ``[t_L, end]``.

Reaching succeeds when: the hand was inserted; |τ6| < 1 N·m throughout reaching; no robot part
touched a non-target part (head, the mannequin's arms, pelvis) before the lift is under way
(``t_L + GRACE_STEPS``); the left hand touched the neck or back and the right hand the knee by
then. Lifting succeeds when reaching did, |τ6| > 1 N·m for at least ``MIN_LIFT_STEPS`` steps
of the lift, and the torso pitch reached ``LIFT_PITCH_THRESHOLD_DEG`` (20°) above supine.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel

from studio.sim.types import Observation, WorldTruth

WRIST_TORQUE_THRESHOLD_NM = 1.0
LIFT_PITCH_THRESHOLD_DEG = 20.0
NON_TARGET_PARTS = frozenset({"head", "arm", "pelvis"})
LEFT_TARGET_PARTS = frozenset({"neck", "back"})
INSERT_X_M = 0.06
INSERT_Y_M = (-0.08, 0.12)
GRACE_STEPS = 10
MIN_LIFT_STEPS = 20
LEFT_WRIST = 5  # index of left j6 in the 14 joints


@dataclass
class Trajectory:
    """Per-step readings needed to judge a trial (appended by :meth:`append`)."""

    wrist_torque_nm: list[float] = field(default_factory=list)
    contacts: list[set[tuple[str, str]]] = field(default_factory=list)
    left_palm_m: list[np.ndarray] = field(default_factory=list)
    neck_m: list[np.ndarray] = field(default_factory=list)
    torso_pitch_rad: list[float] = field(default_factory=list)
    left_hand_height_m: list[float] = field(default_factory=list)

    def append(self, observation: Observation, truth: WorldTruth) -> None:
        self.wrist_torque_nm.append(float(observation.joint_torques_nm[LEFT_WRIST]))
        self.contacts.append({(c.robot_part, c.other_part) for c in observation.contacts})
        self.left_palm_m.append(truth.left_palm_pos_m.copy())
        self.neck_m.append(truth.neck_pos_m.copy())
        self.torso_pitch_rad.append(truth.torso_pitch_rad)
        self.left_hand_height_m.append(float(truth.left_palm_pos_m[2]))

    def __len__(self) -> int:
        return len(self.wrist_torque_nm)


class TrialVerdict(BaseModel):
    """Outcome of one trial, with the reasons a criterion failed."""

    reaching_success: bool
    lifting_success: bool
    insertion_step: int | None
    lift_onset_step: int | None
    max_reach_wrist_torque_nm: float
    max_torso_pitch_deg: float
    reasons: list[str]


def palm_inserted(palm: np.ndarray, neck: np.ndarray) -> bool:
    """The left palm is in the gap under the neck (the insertion criterion)."""
    dx, dy = palm[0] - neck[0], palm[1] - neck[1]
    return abs(dx) < INSERT_X_M and INSERT_Y_M[0] <= dy <= INSERT_Y_M[1] and palm[2] < neck[2]


def reach_end_step(insertion_step: int | None, lift_onset_step: int | None, steps: int) -> int:
    """The step reaching ends before: the lift onset; with no lift, the step after the insertion;
    with no insertion either, the trajectory's end."""
    if lift_onset_step is not None:
        return lift_onset_step
    return insertion_step + 1 if insertion_step is not None else steps


def judge(trajectory: Trajectory) -> TrialVerdict:
    """Apply the reaching and lifting criteria to one trajectory."""
    n = len(trajectory)
    if n == 0:
        raise ValueError("cannot judge an empty trajectory")
    tau = np.abs(np.asarray(trajectory.wrist_torque_nm))
    pitch_deg = np.degrees(np.asarray(trajectory.torso_pitch_rad))
    reasons: list[str] = []

    t_insert = next((t for t in range(n) if palm_inserted(trajectory.left_palm_m[t], trajectory.neck_m[t])), None)
    t_lift = None
    if t_insert is not None:
        t_lift = next((t for t in range(t_insert, n) if tau[t] > WRIST_TORQUE_THRESHOLD_NM), None)
    reach_end = reach_end_step(t_insert, t_lift, n)
    max_reach_tau = float(tau[:reach_end].max()) if reach_end > 0 else 0.0
    window_end = min(n, (t_lift if t_lift is not None else n) + GRACE_STEPS)

    if t_insert is None:
        reasons.append("left hand never reached the gap under the neck")
    if max_reach_tau >= WRIST_TORQUE_THRESHOLD_NM:
        reasons.append(f"left wrist torque {max_reach_tau:.2f} N·m during reaching (limit {WRIST_TORQUE_THRESHOLD_NM} N·m)")
    bad = sorted({f"{r}->{o}" for t in range(window_end) for r, o in trajectory.contacts[t] if o in NON_TARGET_PARTS})
    if bad:
        reasons.append("contact with non-target parts: " + ", ".join(bad))
    left_touch = any(("left_hand", o) in trajectory.contacts[t] for t in range(window_end) for o in LEFT_TARGET_PARTS)
    if not left_touch:
        reasons.append("left hand never touched the neck or back")
    right_touch = any(("right_hand", "knee") in trajectory.contacts[t] for t in range(window_end))
    if not right_touch:
        reasons.append("right hand never touched the knee")
    reaching = not reasons

    lift_steps = int((tau[t_lift:] > WRIST_TORQUE_THRESHOLD_NM).sum()) if t_lift is not None else 0
    max_pitch = float(pitch_deg.max())
    lifting = reaching
    if t_lift is None or lift_steps < MIN_LIFT_STEPS:
        lifting = False
        reasons.append(f"left wrist bore > {WRIST_TORQUE_THRESHOLD_NM} N·m for {lift_steps} lifting steps (need {MIN_LIFT_STEPS})")
    if max_pitch < LIFT_PITCH_THRESHOLD_DEG:
        lifting = False
        reasons.append(f"upper body rose {max_pitch:.1f}° (need {LIFT_PITCH_THRESHOLD_DEG:.0f}°)")
    return TrialVerdict(reaching_success=reaching, lifting_success=lifting, insertion_step=t_insert,
                        lift_onset_step=t_lift, max_reach_wrist_torque_nm=max_reach_tau,
                        max_torso_pitch_deg=max_pitch, reasons=reasons)
