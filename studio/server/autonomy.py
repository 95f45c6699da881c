"""The autonomy desk: run a policy on the live robot from the page, take over, hand back.

The checkpoint is loaded on the request's thread, never on the control thread, into the studio's
policies process (:class:`policy.worker.PolicyHost`: the policy's Python never contends with the
control loop's for the GIL, and the server never imports torch); the last one stays loaded for the
next run of the same file (the demo loop loads nothing per run); the control thread only gets a ready
:class:`~studio.evaluation.autonomy.AutonomousRun`. Each run is recorded as an episode of source
``policy`` (unless asked not to), labelled by the success checker the moment it ends, with its
takeovers in the labels (tag ``takeover``, the operator's steps in the notes).
"""

from __future__ import annotations

import random
import threading
import time
from pathlib import Path

from policy.worker import PolicyHost, RemotePolicy
from studio.episodes.library import EpisodeLibrary
from studio.evaluation.autonomy import AutonomousRun
from studio.server.control_lock import ControlLock
from studio.server.control_thread import ControlThread
from studio.server.exceptions import Conflict, StudioServerError

RUN_STEPS = 260
#: the demo loop draws each run's bed height from the whole range (SPEC: 54-73 cm)
LOOP_BED_HEIGHTS_CM = (54.0, 73.0)


class PolicyUnusable(StudioServerError):
    """A checkpoint that cannot drive (unreadable, not a policy, a drive it cannot take)."""

    status_code = 422


class AutonomyDesk:
    """Runs of a policy on the live robot.

    Args:
        library: Where rollouts are labelled.
        control: The control thread.
        lock: Who may drive.
        policies: The process the policies run in.
    """

    def __init__(self, library: EpisodeLibrary, control: ControlThread, lock: ControlLock,
                 policies: PolicyHost) -> None:
        self.library = library
        self.control = control
        self.lock = lock
        self._loading = threading.Lock()
        self._loop: dict | None = None  # the demo loop: checkpoint, record, client, tally
        self._rng = random.Random()
        self.show_predicted_image = False
        self._steps = RUN_STEPS
        self.policies = policies
        self._policy: RemotePolicy | None = None  # the last checkpoint run, loaded for its next run
        self._policy_key: tuple | None = None
        control.on_rollout = self._label_rollout
        control.on_run_end = self._run_ended

    def run(self, checkpoint: Path, bed_height_cm: float | None, record: bool, client_id: str | None,
            loop: bool = False, steps: int = RUN_STEPS) -> dict:
        """Load ``checkpoint`` (off the control thread) and let it drive from a reset scene; with
        ``loop``, again and again at random bed heights until stopped (a kiosk), keeping a tally."""
        self.lock.check(client_id)
        self._steps = steps
        self._loop = {"checkpoint": checkpoint, "record": record, "client_id": client_id,
                      "tally": {"runs": 0, "reaching": 0, "lifting": 0}} if loop else None
        if loop and bed_height_cm is None:
            bed_height_cm = self._rng.uniform(*LOOP_BED_HEIGHTS_CM)
        return self._start(checkpoint, bed_height_cm, record)

    def _start(self, checkpoint: Path, bed_height_cm: float | None, record: bool) -> dict:
        if not self._loading.acquire(blocking=False):
            raise Conflict("a policy is being loaded; try again in a moment")
        try:
            run = self._load(checkpoint)
        finally:
            self._loading.release()
        run.policy.decode_images = self.show_predicted_image
        if self._loop is not None:
            run.loop = dict(self._loop["tally"])
        episode_id = self.control.call(lambda: self.control.run_policy(run, bed_height_cm, record))
        return {"episode_id": episode_id, "checkpoint": str(checkpoint), "bed_height_cm": self.control.world.bed_height_cm,
                "loop": self._loop is not None}

    def _run_ended(self, run: AutonomousRun) -> None:
        loop = self._loop
        if loop is None or run.verdict is None:
            return
        tally = loop["tally"]
        tally["runs"] += 1
        tally["reaching"] += int(run.verdict.reaching_success)
        tally["lifting"] += int(run.verdict.lifting_success)
        run.loop = dict(tally)
        threading.Thread(target=self._next_in_loop, args=(loop,), name="studio-demo-loop", daemon=True).start()

    def _next_in_loop(self, loop: dict) -> None:
        time.sleep(1.0)  # a moment to see the verdict
        if self._loop is not loop:
            return  # stopped meanwhile
        try:
            self._start(loop["checkpoint"], self._rng.uniform(*LOOP_BED_HEIGHTS_CM), loop["record"])
        except Exception:  # noqa: BLE001 - a refused run ends the loop (shown as no new run)
            self._loop = None

    def set_predicted_image(self, show: bool) -> None:
        """Decode the policy's predicted next left image each step (only while the page shows it)."""
        self.show_predicted_image = show
        run = self.control.autonomy
        if run is not None:
            run.policy.decode_images = show

    def _load(self, checkpoint: Path) -> AutonomousRun:
        try:
            stat = checkpoint.stat()
            key = (str(checkpoint.resolve()), stat.st_size, stat.st_mtime_ns)
            if self._policy is None or self._policy_key != key:
                self._policy, self._policy_key = self.policies.load(checkpoint), key
            policy = self._policy
        except Exception as exc:  # noqa: BLE001 - any unreadable or incompatible file is one line
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise PolicyUnusable(f"{checkpoint.name} cannot drive: {first}") from None
        return AutonomousRun(policy=policy, steps=self._steps, checkpoint=str(checkpoint),
                             model_hash=policy.model_hash)

    def take_over(self, client_id: str | None, via: str = "gizmo") -> AutonomousRun:
        self.lock.check(client_id)
        return self.control.call(lambda: self.control.take_over(via))

    def hand_back(self, client_id: str | None) -> AutonomousRun:
        self.lock.check(client_id)
        return self.control.call(self.control.hand_back)

    def stop(self, client_id: str | None) -> None:
        self.lock.check(client_id)
        self._loop = None
        self.control.call(self.control.stop_policy)

    def _label_rollout(self, run: AutonomousRun, episode_id: str) -> None:
        verdict = run.verdict
        if verdict is None:
            return
        tags = ["rollout"] + (["takeover"] if run.takeovers else [])
        stretches = ", ".join(f"{t.start_step}-{t.end_step if t.end_step is not None else run.step_count}"
                              for t in run.takeovers)
        notes = f"policy {Path(run.checkpoint).name}" + (f"; operator drove steps {stretches}" if stretches else "")
        if verdict.reasons:
            notes += "; checker: " + "; ".join(verdict.reasons)
        self.library.label(episode_id, success=verdict.lifting_success, phase_boundary_step=verdict.lift_onset_step,
                           tags=tuple(tags), notes=notes)
