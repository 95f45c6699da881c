"""The live control thread: owns the world, advances it in 10 ms slices, records at 20 Hz.

Everything that changes the simulation (reset, bed height, source, recording, mode) is
submitted here as an operation and runs between two slices, on this thread — the one that
also renders the eye cameras (an EGL context belongs to one thread). Web layers read the
published :class:`Snapshot`, never ``MjData``; the scene sync reads ``MjData`` under
``world.lock`` only.

Timing: slices are scheduled on an absolute clock (sleep until each deadline, so the period
does not drift). The *control period* is the time between the starts of the slices that
close two consecutive 20 Hz steps: the instant each step's observation is sampled (its
physics takes ~0.1 ms; rendering and recording follow and do not move the sample). A
*missed deadline* is a 20 Hz step whose work (physics, cameras, recording) finished more
than one slice (10 ms) after its deadline, i.e. a whole slice slot was lost; after falling a
full control period behind, the schedule is re-anchored rather than bursting to catch up. A
reset (a new episode: a bed height, a run, a recording that starts from a fresh scene) also
re-anchors it: the new episode's clock starts when its first observation exists, so the reset's
own work (settling the scene, ~5–10 ms) is neither a missed deadline nor a control period.
"""

from __future__ import annotations

import collections
import concurrent.futures
import logging
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, TypeVar

import numpy as np

from studio.control.loop import ControlLoop, StepRecord
from studio.control.source import CommandSource, LiveSourceInfo
from studio.evaluation.autonomy import AutonomousRun
from studio.server.exceptions import Conflict, ControlThreadStopped
from studio.server.recorder import RecorderFactory, RecordingHandle
from studio.sim.types import Command, ImpedanceMode, Observation
from studio.sim.world import CONTROL_PERIOD_S, DEFAULT_BED_HEIGHT_CM, INITIAL_JOINT_ANGLES_RAD, SLICE_S, World, WorldConfig
from studio.teleop.gizmo import GizmoSource
from studio.teleop.scripted import ScriptedDemonstrator

log = logging.getLogger(__name__)
T = TypeVar("T")

# Sources that drive themselves, built afresh for each episode from the world and a seed.
SELF_DRIVING: dict[str, type[ScriptedDemonstrator]] = {"scripted": ScriptedDemonstrator}
# Every source the page may select: the operator-driven ones (built once), then the self-driving ones,
# then the learned policy (started with a checkpoint by run_policy, not by selecting it).
POLICY = "policy"
SOURCES = ("gizmo", "pose_stream", *SELF_DRIVING, POLICY)


@dataclass(frozen=True)
class RecordingStatus:
    recording: bool = False
    episode_id: str | None = None
    steps: int = 0
    max_steps: int | None = None
    last_episode_id: str | None = None
    last_error: str | None = None
    #: why the last recording ended: stopped, finished, reset, source changed, write failed, ...
    last_end_reason: str | None = None


@dataclass(frozen=True)
class Snapshot:
    """What the web layers may read: published by the control thread every 20 Hz step."""

    observation: Observation
    source: str
    source_done: bool
    operator_mode: ImpedanceMode
    bed_height_cm: float
    recording: RecordingStatus
    pose_status: dict[str, Any] = field(default_factory=dict)
    last_error: str | None = None
    held_for: str | None = None
    autonomy: dict[str, Any] | None = None
    serial: int = 0


class _Hold(CommandSource):
    """Keeps the current targets: what a finished demonstration or a failed source leaves."""

    name = "hold"

    def __init__(self, world: World) -> None:
        self._world = world

    def command(self, observation: Observation) -> Command:
        return self._world.hold()


class ControlThread:
    """The one owner of the live world.

    Args:
        recorder_factory: Opens episode recorders (``None``: recording unavailable).
        bed_height_cm: Initial bed height.
        slice_s: Length of one slice (10 ms).
        make_pose_source: Builds the pose-stream source from the world's model (``None``: no
            pose stream).
    """

    def __init__(self, recorder_factory: RecorderFactory | None = None,
                 bed_height_cm: float = DEFAULT_BED_HEIGHT_CM, slice_s: float = SLICE_S,
                 make_pose_source: Callable[[Any], CommandSource] | None = None) -> None:
        self._recorder_factory = recorder_factory
        self._bed_height_cm = bed_height_cm
        self.slice_s = slice_s
        self._make_pose_source = make_pose_source
        self._ops: collections.deque[tuple[Callable[[], Any], concurrent.futures.Future]] = collections.deque()
        self._ops_wakeup = threading.Event()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._closer = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="recorder-close")
        self.world: World | None = None
        self.loop: ControlLoop | None = None
        self.gizmo: GizmoSource | None = None
        self.pose: CommandSource | None = None
        # operator-driven sources by name (built once, with the world)
        self._operated: dict[str, CommandSource] = {}
        # the self-driving source of the current episode, while one is selected
        self._demonstrator: CommandSource | None = None
        self._hold: _Hold | None = None
        self.source_name = "gizmo"
        self._source_done = False
        self.operator_mode = ImpedanceMode.SOFT
        self._recording: RecordingHandle | None = None
        self._rec_status = RecordingStatus()
        self._next_seed = 0
        self._episode_seed: int | None = None
        self._rec_max_steps: int | None = None
        self._snapshot: Snapshot | None = None
        self._serial = 0
        self.last_error: str | None = None
        self.fatal_error: str | None = None
        # why the simulation is frozen (an episode under review), or None while it runs
        self.held_for: str | None = None
        # the policy's run while "policy" is the source (its telemetry is published every step)
        self.autonomy: AutonomousRun | None = None
        #: called (on the recorder's closing thread) with a finished run and its episode id
        self.on_rollout: Callable[[AutonomousRun, str], None] | None = None
        #: called on the control thread when a run has judged its last step
        self.on_run_end: Callable[[AutonomousRun], None] | None = None
        # timing (written by the control thread, read by stats())
        self._periods_s: collections.deque[float] = collections.deque(maxlen=20 * 600)
        self._work_s: collections.deque[float] = collections.deque(maxlen=100 * 60)
        self._latencies_s: collections.deque[float] = collections.deque(maxlen=60 * 600)
        self.missed_deadlines = 0
        self._reanchor = False  # set by a reset: the slice schedule restarts with the new episode
        self.control_steps = 0
        self._stats_mutex = threading.Lock()

    # ------------------------------------------------------------ lifecycle
    def start(self, timeout_s: float = 60.0) -> None:
        """Start the thread; returns once the world is built and the first snapshot is out."""
        self._thread = threading.Thread(target=self._main, name="studio-control", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise RuntimeError(f"control thread did not start within {timeout_s:.0f} s")
        if self.fatal_error:
            raise RuntimeError(f"control thread failed to start: {self.fatal_error}")

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the loop; an episode being recorded is closed (nothing recorded is lost)."""
        self._stop.set()
        self._ops_wakeup.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        self._closer.shutdown(wait=True)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive() and not self._stop.is_set()

    @property
    def snapshot(self) -> Snapshot:
        snap = self._snapshot
        if snap is None:
            raise ControlThreadStopped("the control thread has not started")
        return snap

    # ------------------------------------------------------------ operations
    def submit(self, fn: Callable[[], T]) -> concurrent.futures.Future:
        """Run ``fn`` on the control thread between two slices; returns a Future of its result."""
        future: concurrent.futures.Future = concurrent.futures.Future()
        if not self.running:
            future.set_exception(ControlThreadStopped(self.fatal_error or "the control thread is not running"))
            return future
        self._ops.append((fn, future))
        self._ops_wakeup.set()
        return future

    def call(self, fn: Callable[[], T], timeout_s: float = 10.0) -> T:
        """Like :meth:`submit`, blocking for the result (for viser's callback threads)."""
        return self.submit(fn).result(timeout_s)

    def hold_still(self, reason: str | None) -> None:
        """Operation: freeze the simulation for ``reason`` (an episode under review), or run it again (None).

        While frozen no slice is simulated, so leaving the hold finds robot and mannequin exactly
        as they were; operations that would change the scene are refused.

        Raises:
            Conflict: An episode is being recorded (stop it first).
        """
        if reason is not None and self._recording is not None:
            raise Conflict(f"recording episode {self._recording.episode_id}: stop it before reviewing")
        self.held_for = reason
        self._publish()

    @property
    def driving_source_name(self) -> str:
        """The operator's source under a takeover of the policy, else the selected source."""
        run = self.autonomy
        if self.source_name == POLICY and run is not None and run.driver == "operator":
            return run.operator_name
        return self.source_name

    def run_policy(self, run: AutonomousRun, bed_height_cm: float | None, record: bool) -> str | None:
        """Operation: reset the scene (optionally at a new bed height) and let ``run`` drive; record it
        as an episode of source ``policy`` when ``record``. Returns the episode id (or None).

        Raises:
            Conflict: Recording something else, or the robot holds still for a review.
        """
        self._check_live()
        if self._recording is not None:
            raise Conflict(f"recording episode {self._recording.episode_id}: stop it before running the policy")
        self._stop_recording("source changed")
        if self.autonomy is not None:
            self.autonomy.close()
        self.source_name = POLICY
        self.autonomy = run
        obs = self.world.reset(bed_height_cm=bed_height_cm)
        self._after_reset(obs)
        run.reset(obs)
        self.operator_mode = ImpedanceMode.HARD
        if not record:
            self._publish()
            return None
        status = self._begin_recording(None, notes=f"policy {run.checkpoint}", reset_scene=False,
                                       model_hash=run.model_hash)
        return status.episode_id

    def stop_policy(self) -> None:
        """Operation: the policy stops driving; the robot holds where it is (a recording ends)."""
        if self.source_name != POLICY:
            raise Conflict("the policy is not running")
        self._stop_recording("stopped")
        self._source_done = True
        self._publish()

    def take_over(self, via: str) -> AutonomousRun:
        """Operation: the operator's source ``via`` drives from the targets in force; the policy keeps stepping."""
        run = self.autonomy
        if self.source_name != POLICY or run is None or self._source_done:
            raise Conflict("the policy is not running: nothing to take over")
        if via not in self._operated:
            raise Conflict(f"no {via} source to take over with")
        run.take_over(self.loop.observation, self.world.joint_targets_rad, self.operator_mode,
                      self._operated[via], via)
        self.loop.note_input(None)
        self._publish()
        return run

    def hand_back(self) -> AutonomousRun:
        """Operation: the policy drives again, from the current state."""
        run = self.autonomy
        if self.source_name != POLICY or run is None or run.driver != "operator":
            raise Conflict("the operator is not driving the policy's run: nothing to hand back")
        if self._source_done:
            raise Conflict("the policy's run has ended: nothing to hand back (Run starts another)")
        run.hand_back()
        self._publish()
        return run

    def _check_live(self) -> None:
        if self.held_for is not None:
            raise Conflict(f"the live robot holds still while {self.held_for}: leave review to drive")

    def set_mode(self, mode: str) -> ImpedanceMode:
        """Operation: set or toggle (``"toggle"``) the operator's impedance mode."""
        self._check_live()
        selected = self._info(self.driving_source_name)
        if not selected.operator_driven:
            operated = " or ".join(self._operated)
            raise Conflict(f"{selected.description} switches soft/hard itself; select {operated} to drive")
        if mode == "toggle":
            new = ImpedanceMode.HARD if self.operator_mode == ImpedanceMode.SOFT else ImpedanceMode.SOFT
        else:
            new = ImpedanceMode(mode)
        self.operator_mode = new
        for source in self._operated.values():
            source.set_operator_mode(new)
        self._publish()
        return new

    def reset(self, bed_height_cm: float | None = None) -> Observation:
        """Operation: stop any recording, reset robot and mannequin (optionally a new bed height)."""
        self._check_live()
        self._stop_recording("reset")
        obs = self.world.reset(bed_height_cm=bed_height_cm)
        self._after_reset(obs)
        return obs

    def select_source(self, name: str, seed: int | None = None) -> str:
        """Operation: make ``name`` drive. Operator-driven sources take over the current targets;
        a self-driving one (``scripted``) resets the scene and starts a new demonstration."""
        self._check_live()
        if name not in SOURCES:
            raise Conflict(f"unknown source {name!r}; expected one of {SOURCES}")
        if name == POLICY:
            raise Conflict("the policy starts with a checkpoint: POST /api/autonomy/run (the page's Run button)")
        if name not in self._operated and name not in SELF_DRIVING:
            raise Conflict(f"the {name.replace('_', ' ')} is not available in this build")
        if not self._info(name).operator_driven:
            self._stop_recording("source changed")
            self.source_name = name
            if seed is not None:
                self._next_seed = seed
            obs = self.world.reset()
            self._after_reset(obs)
            return name
        if not self._info(self.source_name).operator_driven and self._recording is not None:
            self._stop_recording("source changed")  # a demonstration's episode ends with it
        self.source_name = name
        self._source_done = False
        self._demonstrator = None
        obs = self.loop.observation
        held = replace(obs, commanded_angles_rad=self.world.joint_targets_rad)
        self._active_source().reset(held)
        self.loop.note_input(None)
        return name

    def record_start(self, max_steps: int | None, operator: str = "", notes: str = "",
                     reset_scene: bool | None = None, model_hash: str | None = None) -> RecordingStatus:
        """Operation: start recording through the recorder (a demonstration restarts first).

        Raises:
            Conflict: Already recording, no library, a review holds the robot, or the policy is
                the source (its runs are recorded from their first step by Run, not midway).
        """
        if self.source_name == POLICY:
            raise Conflict("the policy's runs are recorded by Run from their first step (its record switch); "
                           "pick gizmos, the pose stream or scripted to record yourself")
        return self._begin_recording(max_steps, operator, notes, reset_scene, model_hash)

    def _begin_recording(self, max_steps: int | None, operator: str = "", notes: str = "",
                         reset_scene: bool | None = None, model_hash: str | None = None) -> RecordingStatus:
        self._check_live()
        if self._recorder_factory is None:
            raise Conflict("recording is unavailable: the server has no episode library")
        if self._recording is not None:
            raise Conflict(f"already recording episode {self._recording.episode_id}; stop it first")
        self_driving = not self._info(self.source_name).operator_driven
        if reset_scene is None:
            reset_scene = self_driving
        if reset_scene:
            obs = self.world.reset()
            self._after_reset(obs)
        seed = None
        if self.source_name in SELF_DRIVING:
            seed = self._episode_seed
            self._next_seed = seed + 1
        handle = self._recorder_factory(bed_height_cm=self.world.bed_height_cm, source=self.source_name,
                                        seed=seed, operator=operator, notes=notes, model_hash=model_hash)
        self._recording = handle
        self._rec_max_steps = max_steps
        self.loop.note_input(None)  # input noted before the recording began (the last step's) is not part of it
        self.loop.sink = handle
        self._rec_status = RecordingStatus(True, handle.episode_id, 0, max_steps,
                                           self._rec_status.last_episode_id, None)
        self._publish()
        return self._rec_status

    def record_stop(self) -> concurrent.futures.Future:
        """Operation: stop recording; returns a Future that completes once the file is indexed."""
        if self._recording is None:
            raise Conflict("not recording")
        return self._stop_recording("stopped")

    # ----------------------------------------------------------------- stats
    def stats(self, reset: bool = False) -> dict[str, Any]:
        """Timing figures on the server clock (ms); ``reset`` starts a new measurement window."""
        with self._stats_mutex:
            periods = np.array(self._periods_s) * 1e3
            work = np.array(self._work_s) * 1e3
            lat = np.array(self._latencies_s) * 1e3
            out = {
                "control_period_ms_p50": _pct(periods, 50),
                "control_period_ms_p99": _pct(periods, 99),
                "missed_deadlines": self.missed_deadlines,
                "control_steps": self.control_steps,
                "slice_work_ms_p99": _pct(work, 99),
                "pose_latency_ms_p50": _pct(lat, 50),
                "pose_latency_ms_p99": _pct(lat, 99),
                "pose_latency_samples": int(lat.size),
            }
            if reset:
                self._periods_s.clear()
                self._work_s.clear()
                self._latencies_s.clear()
                self.missed_deadlines = 0
                self.control_steps = 0
        return out

    # ------------------------------------------------------------- internals
    def _main(self) -> None:
        try:
            self.world = World(WorldConfig(bed_height_cm=self._bed_height_cm))
            obs = self.world.observe()
            self.loop = ControlLoop(self.world, obs)
            self.gizmo = GizmoSource(self.world.model, INITIAL_JOINT_ANGLES_RAD)
            self._hold = _Hold(self.world)
            self._operated = {"gizmo": self.gizmo}
            if self._make_pose_source is not None:
                self.pose = self._make_pose_source(self.world.model)
                self._operated["pose_stream"] = self.pose
            self._publish()
        except Exception as exc:  # noqa: BLE001 - reported to start()
            self.fatal_error = f"{type(exc).__name__}: {exc}"
            log.exception("control thread failed to start")
            self._ready.set()
            return
        self._ready.set()
        try:
            self._run()
        except Exception as exc:  # noqa: BLE001 - a crash must not kill the server silently
            self.fatal_error = f"{type(exc).__name__}: {exc}"
            log.error("control thread crashed:\n%s", traceback.format_exc())
        finally:
            self._stop_recording("interrupted" if self.fatal_error else "server stopped", wait=True)
            self._fail_pending_ops()
            if self.world is not None:
                self.world.close()

    def _run(self) -> None:
        slice_s = self.slice_s
        t0 = time.perf_counter()
        k = 0
        last_sample: float | None = None  # start of the slice that closed the last step
        while not self._stop.is_set():
            self._drain_ops()
            if self._reanchor:  # a reset: the new episode's schedule starts now
                self._reanchor = False
                t0, k, last_sample = time.perf_counter(), 0, None
            started = time.perf_counter()
            if self.held_for is not None:  # frozen for review: no physics, no step, no timing sample
                record, last_sample = None, None
            else:
                record = self._tick()
            ended = time.perf_counter()
            k += 1
            if record is not None:
                self._after_step(record)
                ended = time.perf_counter()
                with self._stats_mutex:
                    self.control_steps += 1
                    if ended - (t0 + k * slice_s) > slice_s:
                        self.missed_deadlines += 1
                    if last_sample is not None:
                        self._periods_s.append(started - last_sample)
                last_sample = started
            with self._stats_mutex:
                self._work_s.append(ended - started)
            next_start = t0 + k * slice_s
            now = time.perf_counter()
            if now - next_start > CONTROL_PERIOD_S:
                # far behind (a debugger, a stalled machine): re-anchor instead of bursting
                t0, k = now, 0
                continue
            # sleep until the next slice, running operations as they arrive
            while not self._stop.is_set():
                wait = next_start - time.perf_counter()
                if wait <= 0:
                    break
                if self._ops_wakeup.wait(wait):
                    self._ops_wakeup.clear()
                    self._drain_ops()
                    if self._reanchor:
                        break  # the new episode starts at once, on a schedule of its own

    def _info(self, name: str) -> LiveSourceInfo:
        operated = self._operated.get(name)
        if name == POLICY:
            return AutonomousRun.live
        return operated.live if operated is not None else SELF_DRIVING[name].live

    def _active_source(self) -> CommandSource:
        if self.source_name == POLICY:
            return self.autonomy if self.autonomy is not None and not self._source_done else self._hold
        operated = self._operated.get(self.source_name)
        if operated is not None:
            return operated  # an operator's source keeps driving after a failed slice; the operator decides
        if self._demonstrator is not None and not self._source_done:
            return self._demonstrator
        return self._hold

    def _tick(self) -> StepRecord | None:
        source = self._active_source()
        with self.world.lock:
            try:
                return self.loop.tick(source)
            except Exception as exc:  # noqa: BLE001 - a bad source must not stop the robot
                self.last_error = f"source {self.source_name} failed: {type(exc).__name__}: {exc}"
                log.warning(self.last_error)
                if source is not self._hold:
                    self._source_done = True  # hold from now on
                return self.loop.tick(self._hold)

    def _after_step(self, record: StepRecord) -> None:
        # the operator's input for the next recorded step (each input once, with its step)
        operated = self._operated.get(self.driving_source_name)
        if operated is not None:
            self.loop.note_input(operated.take_input())
        run = self.autonomy if self.source_name == POLICY and not self._source_done else None
        if run is not None:
            run.after_step(record.observation, self.world.truth())
            if run.done(record.observation):
                self._source_done = True
                if self.on_run_end is not None:
                    self.on_run_end(run)  # must return at once (the demo loop starts its next run elsewhere)
        for source in self._operated.values():  # timed even while another source drives
            if source.live.reports_latency:
                latencies = source.pop_latencies_s()
                if latencies:
                    with self._stats_mutex:
                        self._latencies_s.extend(latencies)
        if self._demonstrator is not None and not self._source_done:
            if self._demonstrator.done(record.observation):
                self._source_done = True
        if self._recording is not None:
            handle = self._recording
            if handle.error is not None:
                self._rec_status = replace(self._rec_status, last_error=str(handle.error))
                self._stop_recording("write failed")
            else:
                self._rec_status = replace(self._rec_status, steps=handle.steps)
                done = self._rec_max_steps is not None and handle.steps >= self._rec_max_steps
                if done or (self._demonstrator is not None and self._source_done):
                    self._stop_recording("finished")
                elif run is not None and self._source_done:
                    closing = self._stop_recording("finished")
                    closing.add_done_callback(lambda f, run=run, eid=handle.episode_id: self._rollout_saved(run, eid, f))
        self._publish()

    def _rollout_saved(self, run: AutonomousRun, episode_id: str, closing: concurrent.futures.Future) -> None:
        if closing.exception() is None and self.on_rollout is not None:
            try:
                self.on_rollout(run, episode_id)
            except Exception:  # noqa: BLE001 - a label that cannot be written must not stop the loop
                log.exception("labelling rollout %s failed", episode_id)

    def _after_reset(self, obs: Observation) -> None:
        self._reanchor = True  # a new episode: its clock starts now (see the module's docstring)
        self.loop.reset(obs)
        self._source_done = False
        for source in self._operated.values():
            source.reset(obs)
        if self.source_name in SELF_DRIVING:
            # the next seed advances only when a demonstration is recorded, so pressing Record
            # after watching one records that same demonstration from its start
            self._episode_seed = self._next_seed
            self._demonstrator = SELF_DRIVING[self.source_name](self.world, seed=self._episode_seed)
            self._demonstrator.reset(obs)
        else:
            self._demonstrator = None
        self._publish()

    def _stop_recording(self, reason: str, wait: bool = False) -> concurrent.futures.Future:
        handle, self._recording = self._recording, None
        done: concurrent.futures.Future = concurrent.futures.Future()
        if handle is None:
            done.set_result(self._rec_status)
            return done
        if self.loop is not None:
            self.loop.sink = None
        self._rec_status = replace(self._rec_status, recording=False, steps=handle.steps, episode_id=None,
                                   last_episode_id=handle.episode_id, last_end_reason=reason)

        def close() -> RecordingStatus:
            try:
                handle.close(reason)
            except Exception as exc:  # noqa: BLE001 - reported to the page
                self._rec_status = replace(self._rec_status, last_error=f"closing {handle.episode_id} failed: {exc}")
                raise
            return self._rec_status

        if wait:
            try:
                done.set_result(close())
            except Exception as exc:  # noqa: BLE001
                done.set_exception(exc)
            return done
        return self._closer.submit(close)

    def _drain_ops(self) -> None:
        while self._ops:
            fn, future = self._ops.popleft()
            if not future.set_running_or_notify_cancel():
                continue
            try:
                with self.world.lock:
                    result = fn()
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                future.set_exception(exc)
            else:
                future.set_result(result)

    def _fail_pending_ops(self) -> None:
        while self._ops:
            _, future = self._ops.popleft()
            if future.set_running_or_notify_cancel():
                future.set_exception(ControlThreadStopped("the control thread stopped"))

    def _publish(self) -> None:
        self._serial += 1
        pose_status = self.pose.live_status() if self.pose is not None else {}
        self._snapshot = Snapshot(
            observation=self.loop.observation,
            source=self.source_name,
            source_done=self._source_done,
            operator_mode=self.operator_mode,
            bed_height_cm=self.world.bed_height_cm,
            recording=self._rec_status,
            pose_status=pose_status,
            last_error=self.last_error,
            held_for=self.held_for,
            autonomy=self.autonomy.telemetry() if self.source_name == POLICY and self.autonomy is not None else None,
            serial=self._serial,
        )


def _pct(values: np.ndarray, q: float) -> float | None:
    return float(np.percentile(values, q)) if values.size else None

