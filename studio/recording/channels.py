"""The channels of an episode file and how one step becomes (and comes back from) messages.

Images and joint states use Foxglove's well-known protobuf schemas, so Foxglove shows them
as images and joint plots; the discrete channels are JSON with a JSON Schema. Every message
of step ``n`` carries ``sequence = n``: that is how the reader aligns the channels.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.writer import Writer
from mcap_protobuf.schema import build_file_descriptor_set

from studio.control.loop import StepRecord

LEFT_IMAGE = "/camera/left/image"
RIGHT_IMAGE = "/camera/right/image"
JOINT_STATES = "/joint_states"
JOINT_COMMANDS = "/joint_commands"
IMPEDANCE_MODE = "/impedance_mode"
TELEOP_INPUT = "/teleop/input"
EVENTS = "/events"

#: channels every complete step has; a step missing one of them is not read back
STEP_TOPICS = (LEFT_IMAGE, RIGHT_IMAGE, JOINT_STATES, JOINT_COMMANDS, IMPEDANCE_MODE)

_JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    IMPEDANCE_MODE: {
        "title": "studio.ImpedanceMode",
        "type": "object",
        "properties": {"step": {"type": "integer"}, "mode": {"type": "string", "enum": ["soft", "hard"]}},
    },
    TELEOP_INPUT: {
        "title": "studio.TeleopInput",
        "description": "What the source sent this step: its command and the operator's raw input.",
        "type": "object",
        "properties": {
            "step": {"type": "integer"},
            "source": {"type": "string"},
            "joint_targets_rad": {"type": "array", "items": {"type": "number"}},
            "impedance_mode": {"type": "string"},
            "input": {"type": ["object", "null"]},
        },
    },
    EVENTS: {
        "title": "studio.StepEvents",
        "description": "Mode switches, phase changes and contact begin/end this step, and the contacts now.",
        "type": "object",
        "properties": {
            "step": {"type": "integer"},
            "events": {"type": "array", "items": {"type": "object"}},
            "contacts": {"type": "array", "items": {"type": "object", "properties": {
                "robot_part": {"type": "string"}, "other_part": {"type": "string"}, "force_n": {"type": "number"}}}},
        },
    },
}

_IMAGE_FRAMES = {LEFT_IMAGE: "left_eye", RIGHT_IMAGE: "right_eye"}


def register_channels(writer: Writer) -> dict[str, int]:
    """Register every schema and channel of an episode; returns topic -> channel id."""
    ids: dict[str, int] = {}
    image_schema = writer.register_schema("foxglove.RawImage", "protobuf",
                                          build_file_descriptor_set(RawImage).SerializeToString())
    joints_schema = writer.register_schema("foxglove.JointStates", "protobuf",
                                           build_file_descriptor_set(JointStates).SerializeToString())
    for topic in (LEFT_IMAGE, RIGHT_IMAGE):
        ids[topic] = writer.register_channel(topic, "protobuf", image_schema, {"frame_id": _IMAGE_FRAMES[topic]})
    ids[JOINT_STATES] = writer.register_channel(JOINT_STATES, "protobuf", joints_schema,
                                                {"units": "position rad, velocity rad/s, effort N*m"})
    ids[JOINT_COMMANDS] = writer.register_channel(JOINT_COMMANDS, "protobuf", joints_schema,
                                                  {"units": "position = commanded angle, rad"})
    for topic, schema in _JSON_SCHEMAS.items():
        schema_id = writer.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
        ids[topic] = writer.register_channel(topic, "json", schema_id)
    return ids


class StepEncoder:
    """Turns a :class:`StepRecord` into the serialized messages of its step.

    The protobuf messages are built once and refilled every step, which keeps per-step
    Python work small (recording must cost little next to simulating).

    Args:
        joint_names: Names of the 14 joints, in array order.
    """

    def __init__(self, joint_names: tuple[str, ...]) -> None:
        self._images = {topic: RawImage(frame_id=frame, encoding="rgb8") for topic, frame in _IMAGE_FRAMES.items()}
        self._states = JointStates()
        self._commands = JointStates()
        for name in joint_names:
            self._states.joints.add(name=name, position=0.0, velocity=0.0, effort=0.0)
            self._commands.joints.add(name=name, position=0.0)

    def encode(self, record: StepRecord, stamp_ns: int) -> list[tuple[str, bytes]]:
        obs, command = record.observation, record.command
        seconds, nanos = divmod(stamp_ns, 1_000_000_000)
        out: list[tuple[str, bytes]] = []
        for topic, image in ((LEFT_IMAGE, obs.left_image), (RIGHT_IMAGE, obs.right_image)):
            if image is None:
                raise ValueError("the world must render eye images to record an episode")
            msg = self._images[topic]
            msg.timestamp.seconds, msg.timestamp.nanos = seconds, nanos
            msg.height, msg.width = int(image.shape[0]), int(image.shape[1])
            msg.step = msg.width * 3
            msg.data = np.ascontiguousarray(image, dtype=np.uint8).tobytes()
            out.append((topic, msg.SerializeToString()))
        states = self._states
        states.timestamp.seconds, states.timestamp.nanos = seconds, nanos
        for joint, q, qd, tau in zip(states.joints, obs.joint_angles_rad.tolist(),
                                     obs.joint_velocities_rad_s.tolist(), obs.joint_torques_nm.tolist()):
            joint.position, joint.velocity, joint.effort = q, qd, tau
        out.append((JOINT_STATES, states.SerializeToString()))
        commands = self._commands
        commands.timestamp.seconds, commands.timestamp.nanos = seconds, nanos
        for joint, q in zip(commands.joints, obs.commanded_angles_rad.tolist()):
            joint.position = q
        out.append((JOINT_COMMANDS, commands.SerializeToString()))
        step = obs.step
        out.append((IMPEDANCE_MODE, json.dumps({"step": step, "mode": obs.impedance_mode.value}).encode()))
        out.append((TELEOP_INPUT, json.dumps({
            "step": step, "source": command.source, "joint_targets_rad": list(command.joint_targets_rad),
            "impedance_mode": command.impedance_mode.value, "input": record.teleop_input,
        }, default=_jsonable).encode()))
        out.append((EVENTS, json.dumps({
            "step": step, "events": list(record.events),
            "contacts": [{"robot_part": c.robot_part, "other_part": c.other_part, "force_n": float(c.force_n)}
                         for c in obs.contacts],
        }, default=_jsonable).encode()))
        return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot record a {type(value).__name__} in JSON")


def decode_image(data: bytes) -> np.ndarray:
    msg = RawImage.FromString(data)
    if msg.encoding != "rgb8":
        raise ValueError(f"expected rgb8 images, got {msg.encoding!r}")
    return np.frombuffer(msg.data, dtype=np.uint8).reshape(msg.height, msg.width, 3)


def decode_joint_states(data: bytes) -> tuple[list[float], list[float], list[float]]:
    joints = JointStates.FromString(data).joints
    return ([j.position for j in joints], [j.velocity for j in joints], [j.effort for j in joints])


def decode_joint_positions(data: bytes) -> list[float]:
    return [j.position for j in JointStates.FromString(data).joints]
