"""What a command source offers the live studio (studio.control.source.LiveSourceInfo), per source."""

from __future__ import annotations

import numpy as np
import pytest

import studio  # noqa: F401
import mujoco

from studio.control.source import CommandSource, LiveSourceInfo
from studio.server.messages.pose import PoseMessage
from studio.sim.types import Command, ImpedanceMode
from studio.sim.world import INITIAL_JOINT_ANGLES_RAD, model_path
from studio.teleop.gizmo import GizmoSource
from studio.teleop.perturbed import CommandNoise, PerturbedSource
from studio.teleop.pose_stream import PoseStreamSource
from studio.teleop.scripted import ScriptedDemonstrator


class _Staged(CommandSource):
    name = "staged"

    def __init__(self) -> None:
        self.phase = "reach"

    def command(self, observation) -> Command:
        return Command.from_array(np.zeros(14), ImpedanceMode.HARD, self.name)


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(model_path())


def test_operator_sources_say_so_and_the_demonstrator_drives_itself():
    assert GizmoSource.live.operator_driven and PoseStreamSource.live.operator_driven
    assert PoseStreamSource.live.needs_calibration and PoseStreamSource.live.reports_latency
    assert not GizmoSource.live.needs_calibration and not GizmoSource.live.reports_latency
    assert not ScriptedDemonstrator.live.operator_driven
    assert CommandSource.live == LiveSourceInfo()  # a policy, or anything else: self-driving, nothing to offer


def test_a_self_driving_source_refuses_the_operators_mode():
    with pytest.raises(TypeError, match="switches soft/hard itself"):
        _Staged().set_operator_mode(ImpedanceMode.SOFT)


def test_the_operators_mode_reaches_the_commands(model):
    gizmo = GizmoSource(model, INITIAL_JOINT_ANGLES_RAD)
    pose = PoseStreamSource(model, INITIAL_JOINT_ANGLES_RAD)
    for source in (gizmo, pose):
        source.set_operator_mode(ImpedanceMode.HARD)
        assert source.command(None).impedance_mode is ImpedanceMode.HARD


def test_the_pose_streams_input_is_handed_over_once_per_frame(model):
    pose = PoseStreamSource(model, INITIAL_JOINT_ANGLES_RAD)
    assert pose.take_input() is None
    pose.submit(PoseMessage(t=0.5, seq=1, segments={"LeftHand": (1.0, 0.0, 0.0, 0.0)}).to_frame())
    first = pose.take_input()
    assert first == {"type": "pose", "t": 0.5, "seq": 1, "segments": {"LeftHand": [1.0, 0.0, 0.0, 0.0]}}
    assert pose.take_input() is None  # the same frame is not recorded twice
    pose.submit(PoseMessage(t=0.6, seq=2, segments={"LeftHand": (1.0, 0.0, 0.0, 0.0)}).to_frame())
    assert pose.take_input()["seq"] == 2
    assert pose.live_status()["calibrated"] is False and pose.live_status() == pose.status


def test_a_perturbed_source_passes_on_what_the_wrapped_one_offers():
    inner = _Staged()
    pushed = PerturbedSource(inner, CommandNoise(std_rad=0.01, tau_s=0.5, seed=0))
    assert pushed.phase == "reach"
    inner.phase = "lift"
    assert pushed.phase == "lift"  # read through, not copied
    assert pushed.live is inner.live
