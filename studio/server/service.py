"""The studio as one object: control thread, episode library, viser scene, control lock, token.

Both the HTTP API and the 3D view's hotkeys act through :class:`StudioService`, so a key
pressed in the viser view and a button on the page do exactly the same thing.
"""

from __future__ import annotations

import contextlib
import gc
import io
import ipaddress
import itertools
import os
import secrets
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Callable
from typing import Any

import viser

from policy.worker import PolicyHost

from studio.episodes.library import DEFAULT_DATA_DIR, EpisodeLibrary
from studio.server.control_lock import ControlLock
from studio.server.control_thread import ControlThread, RecordingStatus
from studio.server.exceptions import Conflict, NotPoseOwner, PoseStreamUnavailable, WeakToken
from studio.server.autonomy import AutonomyDesk
from studio.server.jobs_desk import DEFAULT_START, JobsDesk
from studio.server.keys import REVIEW_ACTIONS
from studio.server.recorder import library_recorder_factory
from studio.server.review import ReviewDesk
from studio.server.scene import DEFAULT_FPS, LiveScene
from studio.sim.types import ImpedanceMode
from studio.sim.world import DEFAULT_BED_HEIGHT_CM, INITIAL_JOINT_ANGLES_RAD
from studio.teleop.exceptions import PoseMessageError
from studio.teleop.pose_stream import PoseStreamSource

TOKEN_ENV = "STUDIO_TOKEN"
#: a shorter token is refused: a guessable one is no lock (a generated one has 32 characters)
MIN_TOKEN_CHARS = 16
RECORD_STOP_TIMEOUT_S = 30.0


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``: the hosts that need no token."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class StudioConfig:
    """How to run the studio.

    Attributes:
        host: Interface for the page and API. Anything but loopback requires the token.
        port: HTTP port (0 = any free port).
        viser_port: Port of the viser server (0 = any free port). Viser binds loopback
            always; in token mode the page reaches it through the authenticated ``/viser/``
            proxy on ``port``.
        data_dir: The episode library's folder.
        token: Access token; ``None`` takes ``$STUDIO_TOKEN``, or a fresh random one when the
            host is not loopback. On loopback without either, no token is required.
        bed_height_cm: Bed height at start.
        scene_fps: 3D scene updates per second.
        job_command: What runs a job (``[python, -m, studio]`` when None; tests put a stand-in here).
    """

    host: str = "127.0.0.1"
    port: int = 8000
    viser_port: int = 8080
    data_dir: Path = field(default_factory=lambda: Path(DEFAULT_DATA_DIR))
    token: str | None = None
    bed_height_cm: float = DEFAULT_BED_HEIGHT_CM
    scene_fps: float = DEFAULT_FPS
    job_command: list[str] | None = None

    def resolved_token(self) -> str | None:
        """The token the server will require: the given one, else ``$STUDIO_TOKEN``, else a fresh
        random one off loopback (printed at start), else none.

        Raises:
            WeakToken: The given or environment token is shorter than :data:`MIN_TOKEN_CHARS`.
        """
        for token, where in ((self.token, "the access token"), (os.environ.get(TOKEN_ENV), f"${TOKEN_ENV}")):
            if token:
                if len(token) < MIN_TOKEN_CHARS:
                    raise WeakToken(f"{where} must be at least {MIN_TOKEN_CHARS} characters, got {len(token)} "
                                    f"(unset it and the studio generates one off loopback)")
                return token
        return None if is_loopback(self.host) else secrets.token_urlsafe(24)


class StudioService:
    """Everything behind the API. ``start()`` builds it, ``stop()`` tears it down."""

    def __init__(self, config: StudioConfig) -> None:
        self.config = config
        self.token = config.resolved_token()
        self.viser_via_proxy = self.token is not None
        self.lock = ControlLock()
        self.library: EpisodeLibrary | None = None
        self.control: ControlThread | None = None
        self.viser: viser.ViserServer | None = None
        self.scene: LiveScene | None = None
        self.review: ReviewDesk | None = None
        self.jobs: JobsDesk | None = None
        self.autonomy: AutonomyDesk | None = None
        self.policies: PolicyHost | None = None  # the process that runs policies (started with the service)
        #: sends a key to the page of a studio client id (set by the app's state hub); False if it has none
        self.relay_key: Callable[[str, str], bool] | None = None
        self.started_at = time.monotonic()
        self._pose_owner: object | None = None
        self._pose_serials: dict[int, int] = {}  # id(connection) -> order of connection, while connected
        self._pose_order = itertools.count(1)
        self._pose_mutex = threading.Lock()

    # ------------------------------------------------------------ lifecycle
    def start(self) -> None:
        self.policies = PolicyHost(threads=1)  # no torch here: the child imports it while we start
        self.library = EpisodeLibrary(self.config.data_dir)
        self.control = ControlThread(
            recorder_factory=library_recorder_factory(self.library),
            bed_height_cm=self.config.bed_height_cm,
            make_pose_source=lambda model: PoseStreamSource(model, INITIAL_JOINT_ANGLES_RAD, watchdog_s=0.25),
        )
        self.control.start()
        self.review = ReviewDesk(self.library, self.control, self.lock)
        self.jobs = JobsDesk(self.library, command_prefix=self.config.job_command,
                             describe_checkpoint=self.policies.describe)
        self.jobs.start()  # a job left running by a previous studio is marked interrupted (resumable)
        self.autonomy = AutonomyDesk(self.library, self.control, self.lock, self.policies)
        viser_host = self.config.host if is_loopback(self.config.host) else "127.0.0.1"
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner; ours goes to stderr
            self.viser = viser.ViserServer(host=viser_host, port=self.config.viser_port, verbose=False)
        self.scene = LiveScene(self.viser, self.control, self.lock, self.key_actions(), fps=self.config.scene_fps)
        self.scene.show_replay_from(self.review.geom_poses)
        self.scene.build()
        self.scene.start()
        # what is loaded now (models, the scene, the app) lives as long as the server: leave it out of
        # the collector's full passes, which otherwise stall a request that allocates (opening an
        # episode makes thousands of small objects) by tens of ms
        gc.collect()
        gc.freeze()
        self.started_at = time.monotonic()

    def stop(self) -> None:
        if self.jobs is not None:
            self.jobs.stop()  # running jobs end and become interrupted, resumable on the next start
        if self.scene is not None:
            self.scene.stop()
        if self.control is not None:
            self.control.stop()
        if self.policies is not None:
            self.policies.close()  # after the control thread: no step is asked of a policy any more
        if self.viser is not None:
            with contextlib.redirect_stdout(io.StringIO()):
                self.viser.stop()
        if self.library is not None:
            self.library.close()

    @property
    def viser_port(self) -> int:
        return self.viser.get_port() if self.viser is not None else self.config.viser_port

    # -------------------------------------------------------------- actions
    def key_actions(self) -> dict[str, Any]:
        """Actions the 3D view's hotkeys trigger, by name; each returns a short confirmation."""
        actions: dict[str, Any] = {
            "toggle_mode": lambda client: f"impedance: {self.set_mode('toggle', client).value}",
            "record_start": lambda client: f"recording {self.record_start(client).episode_id}",
            "record_stop": lambda client: f"stopped: {self.record_stop(client).last_episode_id}",
            "takeover": lambda client: self.toggle_takeover(client),
        }
        for action in REVIEW_ACTIONS:  # the Episodes view's keys act on the page's timeline and labels
            actions[action] = lambda client, action=action: self._relay_review_key(client, action)
        return actions

    def run_policy(self, policy: str | None, bed_height_cm: float | None, record: bool, client_id: str | None,
                   loop: bool = False, steps: int = 260) -> dict:
        path = self.jobs.resolve_policy(policy) if policy else DEFAULT_START
        return self.autonomy.run(path, bed_height_cm, record, client_id, loop=loop, steps=steps)

    def toggle_takeover(self, client_id: str | None, via: str = "gizmo") -> str:
        """The takeover key: the operator takes over from the policy, or hands back to it."""
        run = self.control.autonomy
        if self.control.source_name == "policy" and run is not None and run.driver == "operator":
            self.autonomy.hand_back(client_id)
            return "handed back to the policy"
        self.autonomy.take_over(client_id, via)
        return f"you drive ({via}); O hands back"

    def _relay_review_key(self, client_id: str | None, action: str) -> str:
        if client_id is None or self.relay_key is None or not self.relay_key(client_id, action):
            raise Conflict("open the Episodes view on the studio page: this 3D view is not paired with a page")
        return ""

    def set_mode(self, mode: str, client_id: str | None) -> ImpedanceMode:
        self.lock.check(client_id)
        return self.control.call(lambda: self.control.set_mode(mode))

    def set_bed_height(self, bed_height_cm: float, client_id: str | None) -> float:
        self.lock.check(client_id)

        def move_bed() -> float:
            self.control.reset(bed_height_cm)
            return self.control.world.bed_height_cm

        return self.control.call(move_bed)

    def reset(self, bed_height_cm: float | None, client_id: str | None) -> None:
        self.lock.check(client_id)
        self.control.call(lambda: self.control.reset(bed_height_cm))

    def select_source(self, source: str, seed: int | None, client_id: str | None) -> str:
        self.lock.check(client_id)
        return self.control.call(lambda: self.control.select_source(source, seed))

    def record_start(self, client_id: str | None, max_steps: int | None = 260, operator: str = "",
                     notes: str = "", reset_scene: bool | None = None) -> RecordingStatus:
        self.lock.check(client_id)
        if not operator:
            holder = self.lock.holder
            operator = holder.label if holder is not None else ""
        return self.control.call(lambda: self.control.record_start(max_steps, operator, notes, reset_scene))

    def record_stop(self, client_id: str | None) -> RecordingStatus:
        """Stop recording; returns once the episode file is closed and indexed."""
        self.lock.check(client_id)
        closing = self.control.call(self.control.record_stop)
        return closing.result(RECORD_STOP_TIMEOUT_S)

    # ---------------------------------------------------------- pose stream
    @property
    def pose_connections(self) -> int:
        """Open pose-stream connections."""
        return len(self._pose_serials)

    def pose_connected(self, connection: object) -> None:
        """A pose connection opened (its place in the order decides who owns the stream)."""
        with self._pose_mutex:
            self._pose_serials[id(connection)] = next(self._pose_order)

    def pose_driving(self) -> bool:
        """The pose stream's frames move the robot now (it is the source, or the operator's takeover of a run)."""
        control = self.control
        if control.source_name == "pose_stream":
            return True
        run = control.autonomy
        return control.source_name == "policy" and run is not None and run.driver == "operator" \
            and run.operator_name == "pose_stream"

    def pose_input(self, connection: object, client_id: str | None, label: str | None = None) -> PoseStreamSource:
        """The pose source, for a connection about to submit; a new sender starts a new stream.

        Once a connection has sent, no older connection can take the stream from it: an older
        one still sending (a closed tab's backlog, a second device) is refused while the newer
        one is connected, so its frames cannot restart the stream under it or be recorded as
        its input. When the owner leaves, the next connection to send takes the stream as a new
        one: it must calibrate again (its old calibration is not reused: the performer may have
        moved meanwhile); ``label`` names it on the page.

        Raises:
            ControlHeld: Another browser holds the control lock.
            Conflict: The pose stream is unavailable, or a newer connection owns it.
        """
        self.lock.check(client_id)
        pose = self.control.pose
        if pose is None:
            raise PoseStreamUnavailable("the pose stream is not available")
        with self._pose_mutex:
            if self._pose_owner is not connection:
                owner = self._pose_owner  # always a connected one: cleared when it disconnects
                order = self._pose_serials.get
                if owner is not None and order(id(connection), 0) < order(id(owner), 0):
                    raise NotPoseOwner("a newer pose connection owns the stream; this one's frames are ignored "
                                   "(close the other sender, or reconnect this one)")
                self._pose_owner = connection
                pose.start_stream()
                pose.sender = label
                run = self.control.autonomy
                if self.control.source_name == "policy" and run is not None and run.driver == "policy":
                    self.control.submit(lambda: self.control.take_over("pose_stream"))  # a stream starting takes over
        return pose

    def calibrate_pose(self, client_id: str | None, pose_name: str = "initial") -> dict:
        """The page's calibrate button: the latest frame stands for ``pose_name`` (default: the robot's initial pose)."""
        self.lock.check(client_id)
        pose = self.control.pose
        if pose is None:
            raise PoseStreamUnavailable("the pose stream is not available")
        try:
            pose.calibrate(pose_name)
        except PoseMessageError as exc:
            raise Conflict(str(exc)) from None
        return pose.status

    def pose_disconnected(self, connection: object) -> None:
        with self._pose_mutex:
            self._pose_serials.pop(id(connection), None)
            if self._pose_owner is connection:
                self._pose_owner = None
                if self.control is not None and self.control.pose is not None:
                    self.control.pose.sender = None
