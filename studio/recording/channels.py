"""The channels of an episode file and how one step becomes (and comes back from) messages.

Images, joint states and the mannequin's body poses use Foxglove's well-known protobuf
schemas, so Foxglove shows them as images, joint plots and transforms; the discrete channels
are JSON with a JSON Schema. Every message of step ``n`` carries ``sequence = n``: that is how
the reader aligns the channels.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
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
POLICY_TELEMETRY = "/policy/telemetry"
EVENTS = "/events"
#: one transform per mannequin body, parent ``world`` (files recorded before it lack the channel)
MANNEQUIN_TRANSFORMS = "/mannequin/transforms"
WORLD_FRAME = "world"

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
    POLICY_TELEMETRY: {
        "title": "studio.PolicyTelemetry",
        "description": "What a policy saw and thought at the step: attention points (pixels), SKNet a / b per "
                       "modality and a per branch channel (sk_a_channels; b = 1 - a), who drove (policy or "
                       "operator). Only steps a policy run recorded.",
        "type": "object",
        "properties": {
            "step": {"type": "integer"},
            "driver": {"type": "string"},
            "points_current_px": {"type": "array"}, "points_predicted_px": {"type": "array"},
            "points_right_px": {"type": "array"},
            "sk_a": {"type": ["object", "null"]}, "sk_b": {"type": ["object", "null"]},
            "sk_a_channels": {"type": ["object", "null"]},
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
    transforms_schema = writer.register_schema("foxglove.FrameTransforms", "protobuf",
                                               build_file_descriptor_set(FrameTransforms).SerializeToString())
    ids[MANNEQUIN_TRANSFORMS] = writer.register_channel(MANNEQUIN_TRANSFORMS, "protobuf", transforms_schema,
                                                        {"units": "translation m, rotation unit quaternion"})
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
        self._transforms = FrameTransforms()
        self._transform_bodies: tuple[str, ...] = ()
        self._transform_parts: list[tuple[Any, Any, Any]] = []  # (timestamp, translation, rotation) per body

    def _transforms_for(self, bodies: tuple[str, ...]) -> FrameTransforms:
        """The transforms message for these bodies, built on first use (and again only if they change)."""
        if bodies != self._transform_bodies:
            self._transforms = FrameTransforms()
            for body in bodies:
                self._transforms.transforms.add(parent_frame_id=WORLD_FRAME, child_frame_id=body)
            self._transform_parts = [(t.timestamp, t.translation, t.rotation) for t in self._transforms.transforms]
            self._transform_bodies = bodies
        return self._transforms

    def encode(self, record: StepRecord, stamp_ns: int) -> list[tuple[str, bytes]]:
        obs, command = record.observation, record.command
        seconds, nanos = divmod(stamp_ns, 1_000_000_000)
        out: list[tuple[str, bytes]] = []
        poses = record.mannequin
        if poses is not None:  # first: a step that has every STEP_TOPIC then has its poses too
            transforms = self._transforms_for(poses.bodies)
            for (stamp, translation, rotation), p, q in zip(self._transform_parts, poses.positions_m.tolist(),
                                                            poses.wxyz.tolist()):
                stamp.seconds, stamp.nanos = seconds, nanos
                translation.x, translation.y, translation.z = p
                rotation.w, rotation.x, rotation.y, rotation.z = q
            out.append((MANNEQUIN_TRANSFORMS, transforms.SerializeToString()))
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
        if record.annotations is not None:
            out.append((POLICY_TELEMETRY, json.dumps({"step": step, **record.annotations}, default=_jsonable).encode()))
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
    positions, velocities, efforts = [], [], []
    for j in JointStates.FromString(data).joints:
        positions.append(j.position)
        velocities.append(j.velocity)
        efforts.append(j.effort)
    return positions, velocities, efforts


def decode_joint_positions(data: bytes) -> list[float]:
    return [j.position for j in JointStates.FromString(data).joints]


def decode_transforms(data: bytes) -> tuple[tuple[str, ...], list[list[float]], list[list[float]]]:
    """Child frame names, translations [B][3] (m) and rotations [B][4] (w, x, y, z) of one message."""
    names, positions, rotations = [], [], []
    for t in FrameTransforms.FromString(data).transforms:  # each submessage looked up once: ~2x faster
        p, q = t.translation, t.rotation
        names.append(t.child_frame_id)
        positions.append((p.x, p.y, p.z))
        rotations.append((q.w, q.x, q.y, q.z))
    return tuple(names), positions, rotations
