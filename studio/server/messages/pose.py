"""The pose-stream protocol of the WebSocket ``/ws/pose``: its messages, their validation, their schema.

A client (motion-capture bridge, ``studio stream-bvh``, the phone page) sends one JSON text
message per frame::

    {"t": 12.345, "seq": 871, "segments": {"LeftArm": [w, x, y, z], "LeftHand": [w, x, y, z]}}

``t`` is the sender's clock in seconds, ``seq`` a frame counter that grows within a stream
(an integer; ``210.0`` is the integer 210, as JSON Schema counts it), ``segments`` unit
quaternions in the mocap world frame (y up, operator facing +z; see
:mod:`studio.teleop.retarget`) keyed by segment (:data:`~studio.teleop.skeleton.STREAM_SEGMENTS`:
the six arm segments and the torso ``Spine``) or by a joint name a built-in skeleton profile
or the stream's ``segment_map`` resolves (:mod:`studio.teleop.skeleton`). The operator holds a
calibration posture and sends ``{"type": "calibrate", "pose": "initial"}`` (or ``tpose``,
``apose``, ``measured`` with ``bones``); from then on the robot follows. No fresh frame for
250 ms and the robot holds its last targets.

Every error the server answers carries one of :data:`ERROR_CODES` as its ``code``, the
sentence for people beside it in ``error``. What the schema accepts, the parser accepts: the
one thing JSON Schema cannot say, a quaternion's unit norm, is in its description.

:func:`parse_client_message` validates one raw message; :meth:`PoseMessage.to_frame` hands an
accepted frame to :class:`~studio.teleop.pose_stream.PoseStreamSource`, the command source.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, WithJsonSchema, field_validator

from studio.core.validation import shown, validation_error_line
from studio.teleop.exceptions import PoseMessageError
from studio.teleop.pose_stream import DEFAULT_WATCHDOG_S, MAX_STREAM_NAMES, PoseFrame, Wxyz
from studio.teleop.retarget import CALIBRATION_POSES
from studio.teleop.skeleton import STREAM_SEGMENTS

__all__ = [
    "ERROR_CODES", "MAX_MESSAGE_BYTES", "UNIT_NORM_TOLERANCE", "CalibrateMessage", "PoseErrorCode", "PoseMessage",
    "parse_client_message", "pose_protocol_json_schema",
]

MAX_MESSAGE_BYTES = 16384
#: a quaternion is accepted when | |q| - 1 | <= this, then normalised
UNIT_NORM_TOLERANCE = 0.01
MAX_SEQ = 2**63 - 1
#: what a segment name may look like on the wire (a joint name of some skeleton)
SEGMENT_NAME_PATTERN = r"^[A-Za-z][A-Za-z0-9_:.|\- ]{0,63}$"
_SEGMENT_NAME = re.compile(SEGMENT_NAME_PATTERN)

#: the ``code`` of every error the server sends a pose client
PoseErrorCode = Literal["invalid", "unknown_segment", "rate_limited", "not_active", "not_owner", "not_calibrated",
                        "too_large"]
ERROR_CODES: tuple[str, ...] = get_args(PoseErrorCode)


#: |t| is at most this many seconds (sender clocks, epoch milliseconds included, stay far below)
MAX_ABS_T_S = 1e15
#: a bone direction's components are at most this large (file units)
MAX_ABS_BONE = 1e6

_QUATERNION_SCHEMA = {
    "type": "array", "minItems": 4, "maxItems": 4,
    "items": {"type": "number", "minimum": -1 - UNIT_NORM_TOLERANCE, "maximum": 1 + UNIT_NORM_TOLERANCE},
    "description": f"unit quaternion [w, x, y, z] (norm within {UNIT_NORM_TOLERANCE} of 1), segment frame -> "
                   "mocap world (y up, operator facing +z, operator's left +x)",
}
_SEGMENTS_SCHEMA = {
    "type": "object", "minProperties": 1, "maxProperties": MAX_STREAM_NAMES,
    "propertyNames": {"pattern": SEGMENT_NAME_PATTERN}, "additionalProperties": _QUATERNION_SCHEMA,
    "description": f"orientation per segment: {', '.join(STREAM_SEGMENTS)} (Spine: the torso; with it the arms "
                   "are measured against it), or joint names of a built-in skeleton profile (mixamorig:LeftArm, "
                   "UpperArm_L, ...) or of the stream's segment_map; any non-empty subset (missing segments "
                   "keep their last value). A frame none of whose names maps to a segment is answered with "
                   "error code unknown_segment.",
}
_BONE_SCHEMA = {"type": "array", "items": {"type": "number", "minimum": -MAX_ABS_BONE, "maximum": MAX_ABS_BONE},
                "minItems": 3, "maxItems": 3,
                "not": {"items": {"const": 0}}, "description": "bone direction [x, y, z] in the mocap world, not zero"}


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _finite(value: int | float) -> bool:
    """Finite as a float: a JSON integer too large for one (10**400) is not."""
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def _check_quaternion(segment: str, value: Any) -> Wxyz:
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"expected a quaternion [w, x, y, z] of 4 numbers for {segment}, got {shown(value)}")
    if len(value) != 4:
        raise ValueError(f"expected a quaternion [w, x, y, z] of 4 numbers for {segment}, got {len(value)} items")
    if not all(_is_number(v) for v in value):
        raise ValueError(f"{segment}'s quaternion components must be numbers, got {shown(value)}")
    if not all(_finite(v) for v in value):
        raise ValueError(f"{segment}'s quaternion components must be finite (no NaN/inf), got {shown(value)}")
    norm = math.sqrt(sum(float(v) * float(v) for v in value))
    if norm == 0.0:
        raise ValueError(f"zero quaternion for {segment}; expected a unit quaternion [w, x, y, z]")
    if abs(norm - 1.0) > UNIT_NORM_TOLERANCE:
        raise ValueError(f"expected a unit quaternion (norm 1 ± {UNIT_NORM_TOLERANCE}) for {segment}, "
                         f"got norm {norm:.4g}")
    return tuple(float(v) / norm for v in value)  # type: ignore[return-value]


class PoseMessage(BaseModel):
    """One frame of segment orientations.

    Attributes:
        type: Always ``"pose"``; may be left out on the wire.
        t: The sender's timestamp, seconds (any clock; kept for the record).
        seq: Frame counter; a frame whose ``seq`` is not above the last accepted one is ignored.
        segments: Unit quaternion ``(w, x, y, z)`` per segment (a non-empty subset of
            :data:`SEGMENTS`), mocap world frame; normalised on acceptance.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, title="PoseMessage", json_schema_extra={
        "description": "One frame of segment orientations (the sender's time t in seconds, a frame counter seq "
                       "that grows within a stream, and a unit quaternion per segment)."})

    type: Literal["pose"] = "pose"
    t: Annotated[float, Field(ge=-MAX_ABS_T_S, le=MAX_ABS_T_S, description="sender timestamp, seconds")]
    seq: Annotated[int, Field(ge=0, le=MAX_SEQ, description="frame counter, increasing within a stream "
                                                              "(an integer; 210.0 counts as 210)")]
    segments: Annotated[dict[str, Wxyz], WithJsonSchema(_SEGMENTS_SCHEMA)]

    @field_validator("t", mode="before")
    @classmethod
    def _finite_time(cls, value: Any) -> float:
        if not _is_number(value):
            raise ValueError(f"expected a number of seconds, got {shown(value)}")
        if not _finite(value):
            raise ValueError(f"expected a finite number of seconds, got {shown(value)}")
        if abs(value) > MAX_ABS_T_S:
            raise ValueError(f"expected at most {MAX_ABS_T_S:g} seconds either side of 0, got {shown(value)}")
        return float(value)

    @field_validator("seq", mode="before")
    @classmethod
    def _integer_seq(cls, value: Any) -> int:
        # JSON Schema's integer is a number with no fraction: 210.0 is one, so it is taken as 210
        if isinstance(value, float) and math.isfinite(value) and value.is_integer():
            if not 0 <= value <= MAX_SEQ:
                raise ValueError(f"expected an integer in 0..2^63-1, got {value}")
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"expected an integer frame counter, got {shown(value)}")
        if not 0 <= value <= MAX_SEQ:
            raise ValueError(f"expected an integer in 0..2^63-1, got {value}")
        return value

    @field_validator("segments", mode="before")
    @classmethod
    def _known_unit_segments(cls, value: Any) -> dict[str, Wxyz]:
        if not isinstance(value, Mapping):
            raise ValueError(f"expected an object {{segment: [w, x, y, z]}}, got {shown(value)}")
        if not value:
            raise ValueError(f"expected at least one of {', '.join(STREAM_SEGMENTS)}, got none")
        if len(value) > MAX_STREAM_NAMES:
            raise ValueError(f"expected at most {MAX_STREAM_NAMES} segments, got {len(value)}")
        bad = [k for k in value if not _SEGMENT_NAME.fullmatch(k)]
        if bad:
            raise ValueError(f"segment name {shown(bad[0])} is not a joint name (letters, digits, _:.|- and "
                             "spaces, at most 64, starting with a letter)")
        return {k: _check_quaternion(k, v) for k, v in value.items()}

    def to_frame(self) -> PoseFrame:
        """The validated frame, as the pose-stream source takes it."""
        return PoseFrame(t=self.t, seq=self.seq, segments=dict(self.segments))


def _check_bone(segment: str, value: Any) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3 or not all(_is_number(v) for v in value):
        raise ValueError(f"expected a bone direction [x, y, z] of 3 numbers for {segment}, got {shown(value)}")
    if not all(_finite(v) and abs(v) <= MAX_ABS_BONE for v in value) or not any(v != 0 for v in value):
        raise ValueError(f"{segment}'s bone direction must be finite, within ±{MAX_ABS_BONE:g} and not zero, "
                         f"got {shown(value)}")
    return tuple(float(v) for v in value)  # type: ignore[return-value]


class CalibrateMessage(BaseModel):
    """``{"type": "calibrate"}``: the latest frame becomes the reference.

    Attributes:
        type: Always ``"calibrate"``.
        pose: What the operator holds: ``initial`` (the robot's initial pose, the default),
            ``tpose``, ``apose``, or ``measured`` (from ``bones``).
        bones: For ``measured``: the direction of each segment's bone in the mocap world
            (upper arm: shoulder -> elbow; forearm: elbow -> wrist). Ignored by other poses.
        segment_map: Sender name -> segment for this stream, from now on and for the frames
            already sent (a live suit with its own joint names).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, title="CalibrateMessage", json_schema_extra={
        "description": "The latest frame becomes the reference, standing for the robot pose named by 'pose'."})

    type: Literal["calibrate"]
    pose: Annotated[Literal[CALIBRATION_POSES], Field(  # type: ignore[valid-type]
        description="initial: the robot's initial pose; tpose / apose: arms out sideways / 45° down, elbows "
                    "straight, palms down; measured: from 'bones'")] = "initial"
    bones: Annotated[dict[str, tuple[float, float, float]] | None, WithJsonSchema({
        "type": ["object", "null"], "propertyNames": {"pattern": SEGMENT_NAME_PATTERN},
        "maxProperties": MAX_STREAM_NAMES, "additionalProperties": _BONE_SCHEMA,
        "description": "for pose 'measured': bone direction per segment (upper arm shoulder -> elbow, forearm "
                       "elbow -> wrist), mocap world"})] = None
    segment_map: Annotated[dict[str, str] | None, WithJsonSchema({
        "type": ["object", "null"], "propertyNames": {"pattern": SEGMENT_NAME_PATTERN},
        "maxProperties": MAX_STREAM_NAMES, "additionalProperties": {"enum": list(STREAM_SEGMENTS)},
        "description": "sender name -> segment, overriding the built-in skeleton profiles (two names for one "
                       "segment: the later one here wins)"})] = None

    @field_validator("bones", mode="before")
    @classmethod
    def _bones(cls, value: Any) -> dict[str, tuple[float, float, float]] | None:
        if value is None:
            return None
        if not isinstance(value, Mapping) or len(value) > MAX_STREAM_NAMES:
            raise ValueError(f"expected an object {{segment: [x, y, z]}} of at most {MAX_STREAM_NAMES}, "
                             f"got {shown(value)}")
        for k in value:
            if not _SEGMENT_NAME.fullmatch(k):
                raise ValueError(f"segment name {shown(k)} is not a joint name")
        return {k: _check_bone(k, v) for k, v in value.items()}

    @field_validator("segment_map", mode="before")
    @classmethod
    def _segment_map(cls, value: Any) -> dict[str, str] | None:
        if value is None:
            return None
        if not isinstance(value, Mapping) or len(value) > MAX_STREAM_NAMES:
            raise ValueError(f"expected an object {{name: segment}} of at most {MAX_STREAM_NAMES}, got {shown(value)}")
        for k, v in value.items():
            if not _SEGMENT_NAME.fullmatch(k):
                raise ValueError(f"segment name {shown(k)} is not a joint name")
            if v not in STREAM_SEGMENTS:
                raise ValueError(f"cannot map {shown(k)} to {shown(v)}: expected one of {', '.join(STREAM_SEGMENTS)}")
        return dict(value)


_MESSAGE_TYPES: dict[str, type[BaseModel]] = {"pose": PoseMessage, "calibrate": CalibrateMessage}


def parse_client_message(raw: str | bytes) -> PoseMessage | CalibrateMessage:
    """Validate one raw WebSocket message from a pose-stream client.

    Raises:
        PoseMessageError: Oversize, not UTF-8, malformed JSON, not an object, unknown
            ``type``, missing/unexpected/mistyped fields, NaN/inf, zero or non-unit
            quaternions, unknown segments, a non-integer ``seq``.
    """
    if isinstance(raw, (bytes, bytearray, memoryview)):
        data = bytes(raw)
        if len(data) > MAX_MESSAGE_BYTES:
            raise PoseMessageError(f"message too large: at most {MAX_MESSAGE_BYTES} bytes, got {len(data)}",
                                   code="too_large")
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise PoseMessageError(f"expected UTF-8 JSON text, got undecodable bytes at offset {exc.start}") from None
    elif isinstance(raw, str):
        size = len(raw) if len(raw) > MAX_MESSAGE_BYTES else len(raw.encode("utf-8", "surrogatepass"))
        if size > MAX_MESSAGE_BYTES:
            raise PoseMessageError(f"message too large: at most {MAX_MESSAGE_BYTES} bytes, got {size}", code="too_large")
        text = raw
    else:
        raise PoseMessageError(f"expected a JSON text message, got {type(raw).__name__}")
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PoseMessageError(f"malformed JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise PoseMessageError("malformed JSON: nested too deeply") from None
    except ValueError as exc:  # valid JSON Python will not read: an integer of over 4300 digits
        raise PoseMessageError(f"a number too long to read: {str(exc)[:80]}") from None
    if not isinstance(obj, dict):
        raise PoseMessageError(f"expected a JSON object (a pose frame or {{\"type\": \"calibrate\"}}), "
                               f"got {type(obj).__name__ if obj is not None else 'null'}")
    kind = obj.get("type", "pose")
    model = _MESSAGE_TYPES.get(kind) if isinstance(kind, str) else None
    if model is None:
        raise PoseMessageError(f"unknown message type {shown(kind)}; expected \"pose\" (the default) or \"calibrate\"")
    try:
        return model.model_validate(obj)
    except ValidationError as exc:
        raise PoseMessageError(validation_error_line(exc)) from None


def pose_protocol_json_schema() -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of the messages a client may send on ``/ws/pose``."""
    adapter = TypeAdapter(PoseMessage | CalibrateMessage)
    schema = adapter.json_schema()
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "Repositioning Studio pose stream (WebSocket /ws/pose)",
        "description": (
            "One JSON text message per frame, at most "
            f"{MAX_MESSAGE_BYTES} bytes. A pose frame carries segment orientations as unit quaternions "
            "[w, x, y, z] in the mocap world frame (y up, operator facing +z, operator's left +x; "
            "robot world = (-x, z, y)); with the torso segment Spine the arms are measured against it. "
            "Send {\"type\": \"calibrate\", \"pose\": POSE} while holding POSE (initial: the robot's initial "
            "posture, the default; tpose; apose; measured from bones); frames with seq not above the last accepted are ignored; with no frame for "
            f"{DEFAULT_WATCHDOG_S * 1000:.0f} ms the robot holds. The server answers a bad message with "
            "an error {\"type\": \"error\", \"code\": CODE, \"error\": SENTENCE} and keeps the connection; "
            f"CODE is one of {', '.join(ERROR_CODES)}. JSON Schema cannot say that a quaternion has unit norm "
            f"(within {UNIT_NORM_TOLERANCE}); everything else this schema accepts, the server accepts."
        ),
        "x-error-codes": list(ERROR_CODES),
        **schema,
    }
