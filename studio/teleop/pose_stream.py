"""The IMU-style pose stream as a command source: accepted frames -> retargeted joint targets.

The wire protocol (messages, validation, JSON Schema) is :mod:`studio.server.messages.pose`;
what reaches this source is a :class:`PoseFrame`, already validated: segment orientations as
unit quaternions in the mocap world frame (y up, operator facing +z; see
:mod:`studio.teleop.retarget`), keyed by segment or by a sender's joint names, which the source
maps (:func:`studio.teleop.skeleton.map_stream_names`, plus a calibrate's ``segment_map``). The
operator holds a calibration posture (the robot's initial one, a T- or A-pose, or one measured
from bone directions) and calibrates; from then on the robot follows, relative to the torso
when the stream carries one. No fresh frame for 250 ms and the robot holds its last targets.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

import studio  # noqa: F401
import mujoco

from studio.control.source import CommandSource, LiveSourceInfo
from studio.sim.types import JOINT_NAMES, Command, ImpedanceMode, Observation
from studio.teleop.exceptions import PoseMessageError
from studio.teleop.retarget import CALIBRATION_POSES, SEGMENTS, TORSO_SEGMENT, Retargeter
from studio.teleop.skeleton import STREAM_SEGMENTS, map_stream_names

__all__ = ["CLIP_WINDOW_S", "DEFAULT_WATCHDOG_S", "MAX_STREAM_NAMES", "SEGMENTS", "STREAM_SEGMENTS", "PoseFrame",
           "PoseStreamSource"]

DEFAULT_WATCHDOG_S = 0.25
#: the pose status reports, per joint, the fraction of this many last seconds spent at a limit
CLIP_WINDOW_S = 5.0
#: distinct sender names one stream may use (a bound on what an unmapped stream can make us keep)
MAX_STREAM_NAMES = 64
_AT_LIMIT_RAD = 1e-6

Wxyz = tuple[float, float, float, float]


@dataclass(frozen=True)
class PoseFrame:
    """One accepted frame of segment orientations.

    Attributes:
        t: The sender's timestamp, seconds (any clock; kept for the record).
        seq: Frame counter; a frame whose ``seq`` is not above the last accepted one is ignored.
        segments: Unit quaternion ``(w, x, y, z)`` per segment name as the sender wrote it:
            a segment of :data:`STREAM_SEGMENTS` or a joint name the stream's mapping (a
            built-in skeleton profile, or the calibrate message's ``segment_map``) resolves.
            Mocap world frame.
    """

    t: float
    seq: int
    segments: Mapping[str, Wxyz]

    def rotations_wxyz(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v, dtype=np.float64) for k, v in self.segments.items()}

    def as_record(self) -> dict[str, Any]:
        """The frame as recorded with its step (the JSON of the wire message it came as)."""
        return {"type": "pose", "t": float(self.t), "seq": int(self.seq),
                "segments": {k: [float(c) for c in v] for k, v in self.segments.items()}}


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
        #: the connection that owns the stream, as the server names it (shown on the page); None: none
        self.sender: str | None = None
        self._mode = ImpedanceMode.SOFT
        self._targets = self.retargeter.initial_joint_angles_rad.copy()
        self._latencies_s: deque[float] = deque(maxlen=100_000)
        self.last_input: dict[str, Any] | None = None
        self._taken_input: dict[str, Any] | None = None  # the last_input take_input() handed out
        self._forget_stream()

    def _forget_stream(self) -> None:
        self._latest: dict[str, np.ndarray] = {}
        self._latest_raw: dict[str, np.ndarray] = {}  # by the sender's names, for a later segment_map
        self._explicit_map: dict[str, str] = {}
        self._name_map: dict[str, str] = {}  # sender name -> segment, for the names seen so far
        self._unmapped: list[str] = []
        self._reference: dict[str, np.ndarray] | None = None
        self._reference_pose_rad: np.ndarray | None = None
        self._calibration_pose = "initial"
        self._at_limit: deque[tuple[float, np.ndarray]] = deque()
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

    @property
    def calibrated(self) -> bool:
        """The current stream has calibrated (its frames drive the robot)."""
        return self._reference is not None

    def start_stream(self) -> None:
        """A new client stream begins (e.g. a WebSocket connected).

        Its sequence numbers, segment values and calibration start afresh; the robot holds
        its current targets until the new stream calibrates.
        """
        with self._lock:
            self._forget_stream()
            self.last_input = None  # the previous stream's last frame is not this one's input

    def _remap(self, names: list[str]) -> None:
        """Resolve the names seen so far (called with the lock held)."""
        self._name_map = map_stream_names(names, self._explicit_map)
        self._unmapped = [n for n in names if n not in self._name_map]
        self._latest = {}
        for name in names:  # in arrival order, so a segment sent under two names takes the later
            segment = self._name_map.get(name)
            if segment is not None and name in self._latest_raw:
                self._latest[segment] = self._latest_raw[name]

    def submit(self, msg: PoseFrame, received_at_s: float | None = None) -> list[str]:
        """Accept one frame (thread-safe); a ``seq`` not above the last accepted one is ignored and counted.

        Names that map to no segment are kept (a calibrate with a ``segment_map`` may map them
        later) but drive nothing.

        Args:
            msg: A validated frame (:meth:`studio.server.messages.pose.PoseMessage.to_frame`).
            received_at_s: Arrival time on ``clock``; defaults to now.

        Returns:
            The frame's names that map to no segment (empty when all do).

        Raises:
            PoseMessageError: ``unknown_segment``: none of the frame's names maps to a segment,
                or the stream already uses :data:`MAX_STREAM_NAMES` other names.
        """
        if not isinstance(msg, PoseFrame):
            raise TypeError(f"expected a PoseFrame, got {type(msg).__name__}")
        now = self._clock() if received_at_s is None else float(received_at_s)
        with self._lock:
            new = [n for n in msg.segments if n not in self._latest_raw]
            if self._last_seq is not None and msg.seq <= self._last_seq:
                self._dropped += 1
                names = map_stream_names([*self._latest_raw, *new], self._explicit_map) if new else self._name_map
                if any(n in names for n in msg.segments):
                    return []
                mapped: list[str] = []  # still say that it could not have driven anything
            else:
                mapped = self._accept(msg, new, now)
            unmapped = [n for n in msg.segments if n not in self._name_map]
        if not mapped:
            raise PoseMessageError(f"none of {', '.join(msg.segments)} is a pose-stream segment; expected "
                                   f"{', '.join(STREAM_SEGMENTS)}, joint names of a built-in skeleton profile, "
                                   "or names mapped by a calibrate message's segment_map", code="unknown_segment")
        return unmapped

    def _accept(self, msg: PoseFrame, new: list[str], now: float) -> list[str]:
        """Take a fresh frame (lock held); the segments it drives."""
        if len(self._latest_raw) + len(new) > MAX_STREAM_NAMES:
            raise PoseMessageError(f"this stream already sent {len(self._latest_raw)} segment names; at most "
                                   f"{MAX_STREAM_NAMES} per stream (reconnect to start afresh)",
                                   code="unknown_segment")
        self._last_seq = msg.seq
        self._last_arrival_s = now
        self._frames += 1
        rotations = msg.rotations_wxyz()
        self._latest_raw.update(rotations)
        if new:
            self._remap(list(self._latest_raw))
        mapped = []
        for name, wxyz in rotations.items():
            segment = self._name_map.get(name)
            if segment is not None:
                self._latest[segment] = wxyz
                mapped.append(segment)
        if self._reference is not None and any(s in self._reference for s in mapped):
            self._dirty = True
            self._pending_arrivals_s.append(now)
        self.last_input = msg.as_record()
        return mapped

    def calibrate(self, pose: str = "initial", bones_mocap: Mapping[str, Any] | None = None,
                  segment_map: Mapping[str, str] | None = None) -> None:
        """Take the latest value of every segment seen in this stream as the reference.

        Args:
            pose: What the operator holds now: ``initial`` (the robot's initial pose),
                ``tpose``, ``apose``, or ``measured`` from ``bones_mocap``
                (:meth:`~studio.teleop.retarget.Retargeter.calibration_pose_rad`).
            bones_mocap: For ``measured``: bone direction per segment (or sender name).
            segment_map: Sender name -> segment, for this stream from now on (and for the
                frames already received).

        Raises:
            PoseMessageError: ``not_calibrated`` if no frame that maps to a segment has been
                received yet; ``invalid`` for an unknown pose or segment.
        """
        if pose not in CALIBRATION_POSES:
            raise PoseMessageError(f"unknown calibration pose {pose!r}; expected one of {', '.join(CALIBRATION_POSES)}")
        with self._lock:
            if segment_map is not None:
                unknown = [s for s in segment_map.values() if s not in STREAM_SEGMENTS]
                if unknown:
                    raise PoseMessageError(f"cannot map to {unknown[0]!r}: expected one of {', '.join(STREAM_SEGMENTS)}")
                self._explicit_map = dict(segment_map)
                self._remap(list(self._latest_raw))
            if not self._latest:
                seen = f" (received {', '.join(self._unmapped)}, which map to no segment)" if self._unmapped else ""
                raise PoseMessageError("cannot calibrate: no pose frame received yet" + seen + "; send a frame "
                                       "while holding the calibration posture, then calibrate", code="not_calibrated")
            bones = {self._name_map.get(k, k): np.asarray(v, dtype=np.float64) for k, v in (bones_mocap or {}).items()}
            self._reference_pose_rad = self.retargeter.calibration_pose_rad(pose, bones)
            self._calibration_pose = pose
            self._reference = {k: v.copy() for k, v in self._latest.items()}
            self._at_limit.clear()
            self._dirty = True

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
                self._targets = self.retargeter.retarget(self._latest, self._reference, self._targets,
                                                         self._reference_pose_rad)
                self._dirty = False
                done = self._clock()
                self._latencies_s.extend(done - t for t in self._pending_arrivals_s)
                self._pending_arrivals_s.clear()
                limits = self.retargeter.joint_limits_rad
                at_limit = ((self._targets <= limits[:, 0] + _AT_LIMIT_RAD)
                            | (self._targets >= limits[:, 1] - _AT_LIMIT_RAD))
                self._at_limit.append((now, at_limit))
                while self._at_limit and self._at_limit[0][0] < now - CLIP_WINDOW_S:
                    self._at_limit.popleft()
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
        ``dropped`` (old seq), ``segments`` (calibrated ones, the torso included), ``uncalibrated_segments``
        (received but ignored until the next calibrate), ``torso_relative`` (the arms are measured
        against the torso segment; False: against the world, so turning turns the arms),
        ``calibration_pose``, ``segment_map`` (sender name -> segment, where they differ),
        ``unmapped_names`` (sent, driving nothing), ``clipped_fraction`` (per joint, the fraction
        of the retargeted frames of the last :data:`CLIP_WINDOW_S` s whose target sat at a limit),
        ``sender`` (the connection that owns the stream, as the server names it; None: none)."""
        now = self._clock()
        with self._lock:
            reference = self._reference or {}
            window = [m for t, m in self._at_limit if t >= now - CLIP_WINDOW_S]
            fraction = np.mean(window, axis=0) if window else np.zeros(len(JOINT_NAMES))
            return {
                "calibrated": self._reference is not None,
                "stale": not self._fresh(now),
                "last_seq": -1 if self._last_seq is None else self._last_seq,
                "frames": self._frames,
                "dropped": self._dropped,
                "segments": [s for s in STREAM_SEGMENTS if s in reference],
                "uncalibrated_segments": [s for s in STREAM_SEGMENTS if s in self._latest and s not in reference],
                "torso_relative": TORSO_SEGMENT in reference and TORSO_SEGMENT in self._latest,
                "calibration_pose": self._calibration_pose,
                "segment_map": {n: s for n, s in self._name_map.items() if n != s},
                "unmapped_names": list(self._unmapped),
                "clipped_fraction": {n: round(float(f), 3) for n, f in zip(JOINT_NAMES, fraction, strict=True)},
                "sender": self.sender,
            }

    @property
    def joint_targets_rad(self) -> np.ndarray:
        """The targets ``command()`` returns now."""
        with self._lock:
            return self._targets.copy()
