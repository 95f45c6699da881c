"""The IMU-style pose stream: wire messages and the command source they drive.

A client (motion-capture bridge, ``studio stream-bvh``, the phone page) sends one JSON text
message per frame over the WebSocket ``/ws/pose``::

    {"t": 12.345, "seq": 871, "segments": {"LeftArm": [w, x, y, z], "LeftHand": [w, x, y, z]}}

``t`` is the sender's clock in seconds, ``seq`` a frame counter that grows within a stream,
``segments`` any non-empty subset of :data:`SEGMENTS` with unit quaternions in the mocap
world frame (y up, operator facing +z; see :mod:`studio.teleop.retarget`). The operator holds
the robot's initial posture and sends ``{"type": "calibrate"}``; from then on the robot
follows. No fresh frame for 250 ms and the robot holds its last targets.

:func:`parse_client_message` validates one raw message; :class:`PoseStreamSource` turns the
accepted frames into commands for the one command path.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, WithJsonSchema, field_validator

import studio  # noqa: F401
import mujoco

from studio.control.source import CommandSource, LiveSourceInfo
from studio.core.validation import shown, validation_error_line
from studio.sim.types import Command, ImpedanceMode, Observation
from studio.teleop.exceptions import PoseMessageError
from studio.teleop.retarget import SEGMENTS, Retargeter

__all__ = [
    "MAX_MESSAGE_BYTES", "SEGMENTS", "UNIT_NORM_TOLERANCE", "CalibrateMessage", "PoseMessage", "PoseMessageError",
    "PoseStreamSource", "parse_client_message", "pose_protocol_json_schema",
]

MAX_MESSAGE_BYTES = 16384
#: a quaternion is accepted when | |q| - 1 | <= this, then normalised
UNIT_NORM_TOLERANCE = 0.01
MAX_SEQ = 2**63 - 1
DEFAULT_WATCHDOG_S = 0.25

Wxyz = tuple[float, float, float, float]

_QUATERNION_SCHEMA = {
    "type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4,
    "description": f"unit quaternion [w, x, y, z] (norm within {UNIT_NORM_TOLERANCE} of 1), segment frame -> "
                   "mocap world (y up, operator facing +z, operator's left +x)",
}
_SEGMENTS_SCHEMA = {
    "type": "object", "minProperties": 1, "propertyNames": {"enum": list(SEGMENTS)},
    "properties": {s: _QUATERNION_SCHEMA for s in SEGMENTS}, "additionalProperties": False,
    "description": "orientation per segment; any non-empty subset (missing segments keep their last value)",
}


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_quaternion(segment: str, value: Any) -> Wxyz:
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"expected a quaternion [w, x, y, z] of 4 numbers for {segment}, got {shown(value)}")
    if len(value) != 4:
        raise ValueError(f"expected a quaternion [w, x, y, z] of 4 numbers for {segment}, got {len(value)} items")
    if not all(_is_number(v) for v in value):
        raise ValueError(f"{segment}'s quaternion components must be numbers, got {shown(value)}")
    if not all(math.isfinite(v) for v in value):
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
    t: Annotated[float, Field(description="sender timestamp, seconds")]
    seq: Annotated[int, Field(ge=0, le=MAX_SEQ, description="frame counter, increasing within a stream")]
    segments: Annotated[dict[str, Wxyz], WithJsonSchema(_SEGMENTS_SCHEMA)]

    @field_validator("t", mode="before")
    @classmethod
    def _finite_time(cls, value: Any) -> float:
        if not _is_number(value):
            raise ValueError(f"expected a number of seconds, got {shown(value)}")
        if not math.isfinite(value):
            raise ValueError(f"expected a finite number of seconds, got {value}")
        return float(value)

    @field_validator("seq", mode="before")
    @classmethod
    def _integer_seq(cls, value: Any) -> int:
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
            raise ValueError(f"expected at least one of {', '.join(SEGMENTS)}, got none")
        unknown = [k for k in value if k not in SEGMENTS]
        if unknown:
            raise ValueError(f"unknown segment {shown(unknown[0])}; expected one of {', '.join(SEGMENTS)}")
        return {k: _check_quaternion(k, v) for k, v in value.items()}

    def rotations_wxyz(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v, dtype=np.float64) for k, v in self.segments.items()}


class CalibrateMessage(BaseModel):
    """``{"type": "calibrate"}``: the latest frame becomes the reference (= the robot's initial pose)."""

    model_config = ConfigDict(extra="forbid", frozen=True, title="CalibrateMessage", json_schema_extra={
        "description": "The latest frame becomes the reference, standing for the robot's initial pose."})

    type: Literal["calibrate"]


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
            raise PoseMessageError(f"message too large: at most {MAX_MESSAGE_BYTES} bytes, got {len(data)}")
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise PoseMessageError(f"expected UTF-8 JSON text, got undecodable bytes at offset {exc.start}") from None
    elif isinstance(raw, str):
        size = len(raw) if len(raw) > MAX_MESSAGE_BYTES else len(raw.encode("utf-8", "surrogatepass"))
        if size > MAX_MESSAGE_BYTES:
            raise PoseMessageError(f"message too large: at most {MAX_MESSAGE_BYTES} bytes, got {size}")
        text = raw
    else:
        raise PoseMessageError(f"expected a JSON text message, got {type(raw).__name__}")
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PoseMessageError(f"malformed JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise PoseMessageError("malformed JSON: nested too deeply") from None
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
            "robot world = (-x, z, y)). Send {\"type\": \"calibrate\"} while holding the robot's initial "
            "posture; frames with seq not above the last accepted are ignored; with no frame for "
            f"{DEFAULT_WATCHDOG_S * 1000:.0f} ms the robot holds. The server answers a bad message with "
            "an error and keeps the connection."
        ),
        **schema,
    }


class PoseStreamSource(CommandSource):
    """Command source driven by an IMU-style segment-orientation stream.

    ``submit``/``calibrate`` are called from the network thread, ``command`` from the control
    loop; one lock keeps them consistent. Before calibration, and whenever no frame has
    arrived for ``watchdog_s``, ``command`` holds the last targets.

    Args:
        model: The world's MjModel (joint axes, link frames, joint limits).
        initial_joint_angles_rad: The robot pose the calibration stands for (14).
        watchdog_s: Hold when the newest frame arrived longer ago than this.
        clock: Seconds, monotonic; the server's clock for arrival times and the watchdog.
    """

    name = "pose_stream"
    live = LiveSourceInfo(operator_driven=True, description="the pose stream", needs_calibration=True,
                          reports_latency=True)

    def __init__(self, model: mujoco.MjModel, initial_joint_angles_rad: np.ndarray,
                 watchdog_s: float = DEFAULT_WATCHDOG_S, clock: Callable[[], float] = time.monotonic) -> None:
        if not (math.isfinite(watchdog_s) and watchdog_s > 0):
            raise ValueError(f"watchdog_s must be a positive number of seconds, got {watchdog_s}")
        self.retargeter = Retargeter(model, initial_joint_angles_rad)
        self.watchdog_s = float(watchdog_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._mode = ImpedanceMode.SOFT
        self._targets = self.retargeter.initial_joint_angles_rad.copy()
        self._latencies_s: deque[float] = deque(maxlen=100_000)
        self.last_input: dict[str, Any] | None = None
        self._taken_input: dict[str, Any] | None = None  # the last_input take_input() handed out
        self._forget_stream()

    def _forget_stream(self) -> None:
        self._latest: dict[str, np.ndarray] = {}
        self._reference: dict[str, np.ndarray] | None = None
        self._last_seq: int | None = None
        self._last_arrival_s: float | None = None
        self._pending_arrivals_s: list[float] = []
        self._dirty = False
        self._frames = 0
        self._dropped = 0

    # ------------------------------------------------------------ operator
    @property
    def mode(self) -> ImpedanceMode:
        """The operator's impedance mode; every command carries it."""
        return self._mode

    @mode.setter
    def mode(self, value: ImpedanceMode | str) -> None:
        self._mode = ImpedanceMode(value)

    def set_operator_mode(self, mode: ImpedanceMode) -> None:
        self.mode = mode

    def start_stream(self) -> None:
        """A new client stream begins (e.g. a WebSocket connected).

        Its sequence numbers, segment values and calibration start afresh; the robot holds
        its current targets until the new stream calibrates.
        """
        with self._lock:
            self._forget_stream()
            self.last_input = None  # the previous stream's last frame is not this one's input

    def submit(self, msg: PoseMessage, received_at_s: float | None = None) -> None:
        """Accept one frame (thread-safe); a ``seq`` not above the last accepted one is ignored and counted.

        Args:
            msg: A validated frame.
            received_at_s: Arrival time on ``clock``; defaults to now.
        """
        if not isinstance(msg, PoseMessage):
            raise TypeError(f"expected a PoseMessage, got {type(msg).__name__}")
        now = self._clock() if received_at_s is None else float(received_at_s)
        with self._lock:
            if self._last_seq is not None and msg.seq <= self._last_seq:
                self._dropped += 1
                return
            self._last_seq = msg.seq
            self._last_arrival_s = now
            self._frames += 1
            for segment, wxyz in msg.rotations_wxyz().items():
                self._latest[segment] = wxyz
            if self._reference is not None and any(s in self._reference for s in msg.segments):
                self._dirty = True
                self._pending_arrivals_s.append(now)
            self.last_input = msg.model_dump(mode="json")

    def calibrate(self) -> None:
        """Take the latest value of every segment seen in this stream as the reference (the robot's initial pose).

        Raises:
            PoseMessageError: If no frame has been received yet.
        """
        with self._lock:
            if not self._latest:
                raise PoseMessageError("cannot calibrate: no pose frame received yet; send a frame while holding "
                                       "the robot's initial posture, then calibrate")
            self._reference = {k: v.copy() for k, v in self._latest.items()}
            self._dirty = True

    def receive(self, raw: str | bytes, received_at_s: float | None = None) -> PoseMessage | CalibrateMessage:
        """Parse one raw client message and apply it (a frame is submitted, a calibrate calibrates).

        Raises:
            PoseMessageError: If the message is invalid, or a calibrate comes before any frame.
        """
        now = self._clock() if received_at_s is None else received_at_s
        msg = parse_client_message(raw)
        if isinstance(msg, CalibrateMessage):
            self.calibrate()
        else:
            self.submit(msg, now)
        return msg

    # -------------------------------------------------------------- source
    def reset(self, observation: Observation) -> None:
        """Hold what the world now commands (after a scene reset); fresh frames take over again."""
        with self._lock:
            self._targets = np.array(observation.commanded_angles_rad, dtype=np.float64)
            self._dirty = self._reference is not None and bool(self._latest)

    def _fresh(self, now: float) -> bool:
        return self._last_arrival_s is not None and now - self._last_arrival_s <= self.watchdog_s

    def command(self, observation: Observation) -> Command:
        """Retargeted joint targets, or the last targets when uncalibrated or stale."""
        now = self._clock()
        with self._lock:
            if self._reference is not None and self._dirty and self._fresh(now):
                self._targets = self.retargeter.retarget(self._latest, self._reference, self._targets)
                self._dirty = False
                done = self._clock()
                self._latencies_s.extend(done - t for t in self._pending_arrivals_s)
                self._pending_arrivals_s.clear()
            targets = self._targets.copy()
        return Command.from_array(targets, self._mode, self.name)

    def take_input(self) -> dict[str, Any] | None:
        """The newest accepted frame as recorded (``last_input``), once: None until another arrives."""
        with self._lock:
            latest = self.last_input
            if latest is self._taken_input:
                return None
            self._taken_input = latest
            return latest

    def live_status(self) -> dict[str, Any]:
        return self.status

    def pop_latencies_s(self) -> list[float]:
        """Arrival -> the first ``command()`` that used the frame, seconds (server clock); clears them."""
        with self._lock:
            out = list(self._latencies_s)
            self._latencies_s.clear()
        return out

    @property
    def status(self) -> dict[str, Any]:
        """``calibrated``, ``stale`` (no frame for > watchdog), ``last_seq`` (-1: none), ``frames``,
        ``dropped`` (old seq), ``segments`` (calibrated ones), ``uncalibrated_segments``
        (received but ignored until the next calibrate)."""
        now = self._clock()
        with self._lock:
            reference = self._reference or {}
            return {
                "calibrated": self._reference is not None,
                "stale": not self._fresh(now),
                "last_seq": -1 if self._last_seq is None else self._last_seq,
                "frames": self._frames,
                "dropped": self._dropped,
                "segments": [s for s in SEGMENTS if s in reference],
                "uncalibrated_segments": [s for s in SEGMENTS if s in self._latest and s not in reference],
            }

    @property
    def joint_targets_rad(self) -> np.ndarray:
        """The targets ``command()`` returns now."""
        with self._lock:
            return self._targets.copy()
