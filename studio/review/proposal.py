"""The success checker's proposal for a recorded episode: a verdict and the reach->lift boundary.

The checker (:func:`studio.evaluation.success.judge`) needs what the live run gave it per step:
the left wrist torque and the contacts (recorded as they were), the left palm position (forward
kinematics of the recorded joint angles), the neck centre and the torso pitch (from the
recorded mannequin body poses, with the formulas :meth:`~studio.sim.world.World.truth` uses).
A file recorded before the body-pose channel cannot say where the neck was: no verdict.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from studio.evaluation.success import LEFT_WRIST, Trajectory, judge
from studio.recording.reader import EpisodeData
from studio.review.replay import ReplayKinematics
from studio.sim.mannequin import neck_centre_m, quat_to_mat, torso_pitch_rad
from studio.sim.types import JOINT_NAMES

LEFT_PALM_SITE = "left_palm_site"
_LEFT_WRIST_JOINT = JOINT_NAMES[LEFT_WRIST]
PREDATES_CHANNEL = ("the file predates the mannequin body-pose channel (/mannequin/transforms): "
                    "where the neck was is unknown, so there is no proposal")


class Proposal(BaseModel):
    """What the success checker proposes for an episode, for a reviewer to accept or change."""

    success: bool | None = Field(description="reaching and lifting succeeded; None: no verdict")
    reaching_success: bool | None = Field(description="the reaching criteria held; None: no verdict")
    lifting_success: bool | None = Field(description="the lifting criteria held; None: no verdict")
    boundary_step: int | None = Field(
        description="row index (0-based, into the episode's arrays) of the lift onset: reach before it, lift from it")
    insertion_step: int | None = Field(description="row index at which the left palm entered the gap under the neck")
    reasons: list[str] = Field(description="why a criterion failed, or why there is no verdict")
    basis: Literal["recorded", "unavailable"] = Field(
        description="recorded: judged from the file; unavailable: the file lacks what the checker needs")


def recorded_trajectory(data: EpisodeData, kinematics: ReplayKinematics | None = None) -> Trajectory:
    """The checker's per-step readings rebuilt from a recording with mannequin body poses.

    Raises:
        ValueError: The file has no mannequin body poses, or lacks the neck, torso or left wrist.
    """
    if data.mannequin_bodies is None or data.mannequin_positions_m is None or data.mannequin_wxyz is None:
        raise ValueError(PREDATES_CHANNEL)
    for body in ("mannequin_neck", "mannequin_torso"):
        if body not in data.mannequin_bodies:
            raise ValueError(f"the recorded mannequin has no {body} body")
    if _LEFT_WRIST_JOINT not in data.metadata.joint_names:
        raise ValueError(f"the recorded joints have no {_LEFT_WRIST_JOINT}")
    kin = kinematics or ReplayKinematics.for_episode(data.metadata)
    neck = data.mannequin_bodies.index("mannequin_neck")
    torso = data.mannequin_bodies.index("mannequin_torso")
    palm = kin.site_positions_m(data.joint_angles_rad, LEFT_PALM_SITE)
    necks = neck_centre_m(data.mannequin_positions_m[:, neck], quat_to_mat(data.mannequin_wxyz[:, neck]))
    pitch = torso_pitch_rad(quat_to_mat(data.mannequin_wxyz[:, torso]))
    wrist = data.joint_torques_nm[:, data.metadata.joint_names.index(_LEFT_WRIST_JOINT)]
    return Trajectory(
        wrist_torque_nm=[float(v) for v in wrist],
        contacts=[{(c["robot_part"], c["other_part"]) for c in step} for step in data.contacts],
        left_palm_m=list(palm),
        neck_m=list(necks),
        torso_pitch_rad=[float(v) for v in pitch],
        left_hand_height_m=[float(v) for v in palm[:, 2]],
    )


def propose(data: EpisodeData, kinematics: ReplayKinematics | None = None) -> Proposal:
    """Judge a recorded episode as the success checker judged the live run.

    Args:
        data: The episode (``read_episode(path, images=False)`` is enough).
        kinematics: Kinematics for its bed height (made from its metadata otherwise).
    """
    if data.steps == 0:
        return _unavailable("the episode has no complete steps")
    try:
        trajectory = recorded_trajectory(data, kinematics)
    except ValueError as exc:
        return _unavailable(str(exc))
    verdict = judge(trajectory)
    return Proposal(success=verdict.reaching_success and verdict.lifting_success,
                    reaching_success=verdict.reaching_success, lifting_success=verdict.lifting_success,
                    boundary_step=verdict.lift_onset_step, insertion_step=verdict.insertion_step,
                    reasons=list(verdict.reasons), basis="recorded")


def _unavailable(reason: str) -> Proposal:
    return Proposal(success=None, reaching_success=None, lifting_success=None, boundary_step=None,
                    insertion_step=None, reasons=[reason], basis="unavailable")
