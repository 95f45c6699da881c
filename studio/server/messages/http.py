"""The REST API's bodies and the ``/ws/state`` frames, as pydantic models.

Requests are strict (no type coercion, no extra fields, no NaN/inf); responses describe what
the page and scripts read. The pose-stream protocol is beside this file, in
:mod:`studio.server.messages.pose`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from studio.server.keys import KEYS, Action, View
from studio.sim.world import BED_HEIGHT_RANGE_CM

SourceName = Literal["gizmo", "pose_stream", "scripted", "policy"]
ModeName = Literal["soft", "hard"]
ClientId = Field(pattern=r"^[A-Za-z0-9_-]{4,64}$", description="Random id a browser tab picks for itself")

DEFAULT_EPISODE_STEPS = 260


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class _Response(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ------------------------------------------------------------------ requests
class ModeRequest(_Request):
    """Set or toggle the operator's impedance mode (soft for reaching, hard for lifting)."""

    mode: Literal["soft", "hard", "toggle"]


class BedHeightRequest(_Request):
    """Move the bed; the scene is reset so the mannequin lies on the new mattress."""

    bed_height_cm: float = Field(ge=BED_HEIGHT_RANGE_CM[0], le=BED_HEIGHT_RANGE_CM[1])


class ResetRequest(_Request):
    """Put robot and mannequin back to the start pose, optionally at a new bed height."""

    bed_height_cm: float | None = Field(default=None, ge=BED_HEIGHT_RANGE_CM[0], le=BED_HEIGHT_RANGE_CM[1])


class SourceRequest(_Request):
    """Choose who drives the robot. ``scripted`` resets the scene and starts a demonstration."""

    source: SourceName
    seed: int | None = Field(default=None, ge=0, le=2**31 - 1, description="Demonstrator seed (scripted only)")


class PoseCalibrateRequest(_Request):
    """The page's *Calibrate*: the latest pose frame stands for ``pose`` (see docs/pose-stream.md)."""

    pose: Literal["initial", "tpose", "apose"] = Field(
        default="initial", description="what the operator holds: the robot's initial posture, a T-pose or an A-pose")


class RecordStartRequest(_Request):
    """Start recording an episode through the recorder.

    ``max_steps`` stops the recording by itself after that many 20 Hz steps (260 = 13 s, the
    paper's episode length); ``null`` records until stop.
    """

    max_steps: int | None = Field(default=DEFAULT_EPISODE_STEPS, ge=1, le=72_000)
    operator: str = Field(default="", max_length=80)
    notes: str = Field(default="", max_length=2000)
    reset_scene: bool | None = Field(default=None, description="Reset first; default: yes for scripted, no for live")


class AutonomyRunRequest(_Request):
    """Let a policy drive the live robot from a reset scene (hard mode, 260 steps, 20 Hz)."""

    policy: str | None = Field(default=None, max_length=4096,
                               description="a policies-list path; default: the shipped sknet_dagger.pt")
    bed_height_cm: float | None = Field(default=None, ge=BED_HEIGHT_RANGE_CM[0], le=BED_HEIGHT_RANGE_CM[1])
    record: bool = Field(default=True, description="record the run as an episode of source `policy`")
    steps: int = Field(default=260, ge=1, le=12_000, description="control steps of the run (260 = the paper's 13 s)")
    loop: bool = Field(default=False, description="run again and again at random bed heights (54-73 cm) until "
                                                  "stopped, with a tally of reaching and lifting (a kiosk)")


class PredictedImageRequest(_Request):
    """Decode the policy's predicted next left image each step (costs the decoder: only while shown)."""

    show: bool


class TakeoverRequest(_Request):
    """The operator drives from the targets in force; the policy keeps stepping to hand back to."""

    via: Literal["gizmo", "pose_stream"] = "gizmo"


class ControlRequest(_Request):
    """Take (or, with ``force``, take over) or release the control lock."""

    client_id: str = ClientId
    label: str = Field(default="", max_length=80, description="Shown to the other browsers")
    force: bool = False


class StateClientMessage(_Request):
    """What a page may send on ``/ws/state``: a keep-alive, or the 3D replay's row (the timeline's
    slider while it plays: latest wins, no reply)."""

    type: Literal["ping", "review_seek"]
    step: int | None = Field(default=None, ge=0)


# ----------------------------------------------------------------- responses
class ErrorResponse(_Response):
    """Every refused request: one line saying what was expected and what came."""

    error: str
    code: str = "bad_request"


class HealthResponse(_Response):
    ok: bool
    version: str
    uptime_s: float
    control_running: bool
    viser_port: int


class KeyBinding(_Response):
    key: str = Field(description="KeyboardEvent.key on the page (' ' is the space bar)")
    action: Action
    description: str
    also_in_3d_view: bool
    view: View = Field(description="where the key acts: the live studio, the Episodes view, or both")


class ServerConfigResponse(_Response):
    """What the page needs to assemble itself."""

    viser_port: int
    viser_via_proxy: bool = Field(description="True when viser is reached through /viser/ on this port (token mode)")
    token_required: bool
    bed_height_range_cm: tuple[float, float]
    sources: list[str]
    keys: list[KeyBinding]
    default_episode_steps: int


class ControlLockState(_Response):
    holder: str | None = Field(description="client_id of the browser that drives, or null")
    holder_label: str = ""
    held_for_s: float = 0.0
    refused_actions: int = Field(0, description="actions refused because another client held control (since start)")
    last_refusal: str = Field("", description="the last such refusal's message")


class RecordingState(_Response):
    recording: bool
    episode_id: str | None = None
    steps: int = 0
    max_steps: int | None = None
    last_episode_id: str | None = None
    last_error: str | None = None
    last_end_reason: str | None = Field(None, description="why the last recording ended: stopped, finished (its "
                                                          "steps or the demonstration done), reset, source changed, "
                                                          "write failed")


class LoopStats(_Response):
    """Health of the 20 Hz loop and the input path (server clock)."""

    control_period_ms_p50: float | None
    control_period_ms_p99: float | None
    missed_deadlines: int
    control_steps: int
    slice_work_ms_p99: float | None
    pose_latency_ms_p50: float | None
    pose_latency_ms_p99: float | None
    pose_latency_samples: int
    scene_updates_per_s: float


class PoseStreamState(_Response):
    """What the pose-stream source reports (connected senders, watchdog, calibration)."""

    connections: int
    status: dict


class ViewerCounts(_Response):
    pages: int = Field(description="open /ws/state connections (studio pages, scripts)")
    views_3d: int = Field(description="connected viser clients (embedded 3D views)")


class ReplayStatus(_Response):
    """The 3D replay now: which episode and row, and which browser moves it."""

    active: bool
    episode_id: str | None = None
    step: int = 0
    steps: int = 0
    client_id: str | None = None


class StateResponse(_Response):
    """The robot and studio now. Joint arrays are left j1..j7 then right j1..j7."""

    step: int
    time_s: float
    joint_angles_rad: list[float]
    joint_targets_rad: list[float]
    joint_torques_nm: list[float]
    impedance_mode: ModeName
    operator_mode: ModeName
    recording: bool
    recording_state: RecordingState
    source: SourceName
    source_done: bool
    bed_height_cm: float
    control: ControlLockState
    pose_stream: PoseStreamState
    viewers: ViewerCounts
    loop: LoopStats
    review: ReplayStatus = ReplayStatus(active=False)
    autonomy: dict | None = Field(None, description="the policy's run while it drives: step, who drives, attention "
                                                    "points (px), SKNet a / b, the checker's live reading, the verdict")
    held_for: str | None = Field(None, description="why the live robot holds still (an episode replayed), or null")
    last_error: str | None = None


class ModeResponse(_Response):
    operator_mode: ModeName


class SourceResponse(_Response):
    source: SourceName


class BedHeightResponse(_Response):
    bed_height_cm: float


class StateMessage(StateResponse):
    """``/ws/state`` frame: the state plus both eye images as PNG data URLs (when new)."""

    type: Literal["state"] = "state"
    images: dict[str, str | None] | None = None


class ServerNotice(_Response):
    """A message from the server to one WebSocket client (an error, a status, a pong)."""

    type: Literal["error", "status", "pong", "key"]
    code: str = ""
    error: str = ""
    detail: dict | None = None


def server_config_keys() -> list[KeyBinding]:
    """The keyboard map, shown in the page's help overlay."""
    return [KeyBinding(key=k.key, action=k.action, description=k.description, also_in_3d_view=k.viser_hotkey is not None,
                       view=k.view) for k in KEYS]
