"""The IMU-style pose stream as a command source: accepted frames -> retargeted joint targets.

The wire protocol (messages, validation, JSON Schema) is :mod:`studio.server.messages.pose`;
what reaches this source is a :class:`PoseFrame`, already validated: segment orientations as
unit quaternions in the mocap world frame (y up, operator facing +z; see
:mod:`studio.teleop.retarget`). The operator holds the robot's initial posture and calibrates;
from then on the robot follows. No fresh frame for 250 ms and the robot holds its last targets.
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
from studio.sim.types import Command, ImpedanceMode, Observation
from studio.teleop.exceptions import PoseMessageError
from studio.teleop.retarget import SEGMENTS, Retargeter

__all__ = ["DEFAULT_WATCHDOG_S", "SEGMENTS", "PoseFrame", "PoseStreamSource"]

DEFAULT_WATCHDOG_S = 0.25

Wxyz = tuple[float, float, float, float]


@dataclass(frozen=True)
class PoseFrame:
    """One accepted frame of segment orientations.

    Attributes:
        t: The sender's timestamp, seconds (any clock; kept for the record).
        seq: Frame counter; a frame whose ``seq`` is not above the last accepted one is ignored.
        segments: Unit quaternion ``(w, x, y, z)`` per segment (a non-empty subset of
            :data:`SEGMENTS`), mocap world frame.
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

    def submit(self, msg: PoseFrame, received_at_s: float | None = None) -> None:
        """Accept one frame (thread-safe); a ``seq`` not above the last accepted one is ignored and counted.

        Args:
            msg: A validated frame (:meth:`studio.server.messages.pose.PoseMessage.to_frame`).
            received_at_s: Arrival time on ``clock``; defaults to now.
        """
        if not isinstance(msg, PoseFrame):
            raise TypeError(f"expected a PoseFrame, got {type(msg).__name__}")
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
            self.last_input = msg.as_record()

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
