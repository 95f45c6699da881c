"""The live 3D scene in viser: MJCF geoms as batched primitives, hand gizmos, 3D-view hotkeys.

Every geom of the model becomes an instance of one of three batched meshes (unit box,
unit sphere, unit cylinder, scaled per instance; a capsule is a cylinder plus two spheres),
so one frame of the whole scene is three position arrays and three orientation arrays sent
together in one ``server.atomic()`` block. A sync thread copies the geom poses under
``world.lock`` (the only ``MjData`` read outside the control thread) at ``fps``.

Who may drive from the 3D view: the page opens the viser client with a websocket URL whose
path names the page's client id (``/c/<client_id>``), so a viser connection can be paired
with the browser tab that holds the control lock. Gizmo drags and hotkeys from any other
viser client are refused (the gizmo snaps back, and the client gets a notification).
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh
import viser

import studio  # noqa: F401  (MUJOCO_GL)
import mujoco

from studio.server.control_lock import ControlLock
from studio.server.control_thread import ControlThread
from studio.server.keys import KEYS
from studio.sim.types import ARM_SIDES
from studio.teleop.exceptions import GizmoTargetError
from studio.teleop.gizmo import matrix_to_wxyz

log = logging.getLogger(__name__)

DEFAULT_FPS = 40.0
GIZMO_FOLLOW_PERIOD_S = 0.1
_CLIENT_PATH = re.compile(r"^/c/([A-Za-z0-9_-]{4,64})/?$")


def viser_client_path(client_id: str) -> str:
    """The websocket path a page uses so its viser connection can be paired with it."""
    return f"/c/{client_id}"


@dataclass(frozen=True)
class _Batch:
    """One batched primitive: which geoms, and how each instance is placed."""

    geom_ids: np.ndarray  # geom index per instance
    scales: np.ndarray  # (N, 3)
    colors: np.ndarray  # (N, 3) uint8
    offsets_m: np.ndarray  # (N,) displacement along the geom's z axis (capsule end caps)


def _rgb(model: mujoco.MjModel, geom: int) -> np.ndarray:
    mat = model.geom_matid[geom]
    rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[geom]
    return np.clip(np.asarray(rgba[:3]) * 255.0, 0, 255).astype(np.uint8)


def build_batches(model: mujoco.MjModel) -> dict[str, _Batch]:
    """Group the model's visible geoms into box / sphere / cylinder instances."""
    rows: dict[str, list[tuple[int, tuple[float, float, float], np.ndarray, float]]] = {
        "box": [], "sphere": [], "cylinder": []}
    g = mujoco.mjtGeom
    for i in range(model.ngeom):
        if model.geom_rgba[i, 3] == 0.0 or model.geom_group[i] > 2:
            continue
        size, color, kind = model.geom_size[i], _rgb(model, i), model.geom_type[i]
        if kind == g.mjGEOM_BOX:
            rows["box"].append((i, tuple(2.0 * size), color, 0.0))
        elif kind == g.mjGEOM_SPHERE:
            rows["sphere"].append((i, (size[0],) * 3, color, 0.0))
        elif kind == g.mjGEOM_CYLINDER:
            rows["cylinder"].append((i, (size[0], size[0], 2.0 * size[1]), color, 0.0))
        elif kind == g.mjGEOM_CAPSULE:
            rows["cylinder"].append((i, (size[0], size[0], 2.0 * size[1]), color, 0.0))
            rows["sphere"].append((i, (size[0],) * 3, color, size[1]))
            rows["sphere"].append((i, (size[0],) * 3, color, -size[1]))
        elif kind == g.mjGEOM_ELLIPSOID:
            rows["sphere"].append((i, tuple(size), color, 0.0))
        # planes are drawn as the grid; meshes/hfields are not used by our MJCF
    return {
        name: _Batch(np.array([r[0] for r in items], dtype=int), np.array([r[1] for r in items], dtype=np.float32),
                     np.array([r[2] for r in items], dtype=np.uint8), np.array([r[3] for r in items]))
        for name, items in rows.items() if items
    }


def _unit_mesh(name: str) -> trimesh.Trimesh:
    if name == "box":
        return trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    if name == "sphere":
        return trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    return trimesh.creation.cylinder(radius=1.0, height=1.0, sections=24)


def _mats_to_wxyz(mats: np.ndarray) -> np.ndarray:
    out = np.empty((len(mats), 4))
    for k, mat in enumerate(mats):
        mujoco.mju_mat2Quat(out[k], mat)
    return out


class LiveScene:
    """The viser side of the studio.

    Args:
        server: A started :class:`viser.ViserServer`.
        control: The control thread (its world, its gizmo source, its operations).
        lock: The control lock (who may drive).
        actions: Key actions by name (``toggle_mode``, ``record_start``, ``record_stop``), each
            called with the studio client id of whoever pressed the hotkey.
        fps: Scene updates per second.
    """

    def __init__(self, server: viser.ViserServer, control: ControlThread, lock: ControlLock,
                 actions: dict[str, Callable[[str | None], str]], fps: float = DEFAULT_FPS) -> None:
        self.server = server
        self.control = control
        self.lock = lock
        self._actions = actions
        self.fps = fps
        self._world = control.world
        self._batches = build_batches(self._world.model)
        self._handles: dict[str, viser.BatchedMeshHandle] = {}
        self._gizmos: dict[str, viser.TransformControlsHandle] = {}
        self._dragging = {side: False for side in ARM_SIDES}
        self._pairs: dict[int, str] = {}  # viser client id -> studio client id
        self._pairs_mutex = threading.Lock()
        self._last_notice: dict[int, float] = {}
        self._palm_sites = [self._world.model.site(f"{side}_palm_site").id for side in ARM_SIDES]
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._frames = 0
        self._rate_window = (time.perf_counter(), 0)
        self.updates_per_s = 0.0
        self._status_md: viser.GuiMarkdownHandle | None = None
        self._replay: Callable[[], tuple[np.ndarray, np.ndarray] | None] | None = None
        self._replaying = False

    # ----------------------------------------------------------------- build
    def build(self) -> None:
        """Create the scene, the gizmos, the GUI and the hotkeys (once, before start())."""
        server = self.server
        server.scene.set_up_direction("+z")
        # from across the bed, above the mannequin's feet: both hands, the neck gap and the knees in view
        server.initial_camera.position = (1.1, 1.7, 1.75)
        server.initial_camera.look_at = (-0.2, 0.2, 0.8)
        server.scene.add_grid("/floor", width=6.0, height=6.0, cell_size=0.25, section_size=1.0,
                              plane="xy", position=(0.0, 0.0, 0.0), shadow_opacity=0.2)
        positions, wxyzs = self._poses()
        for name, batch in self._batches.items():
            mesh = _unit_mesh(name)
            self._handles[name] = server.scene.add_batched_meshes_simple(
                f"/world/{name}es" if name == "box" else f"/world/{name}s", mesh.vertices, mesh.faces,
                batched_wxyzs=wxyzs[name], batched_positions=positions[name], batched_scales=batch.scales,
                batched_colors=batch.colors, lod="off", flat_shading=name == "box")
        for side in ARM_SIDES:
            pos, wxyz = self.control.gizmo.palm_pose(side)
            handle = server.scene.add_transform_controls(
                f"/gizmo/{side}_hand", scale=0.16, line_width=2.0, depth_test=False, position=pos, wxyz=wxyz)
            handle.on_update(self._gizmo_callback(side))
            self._gizmos[side] = handle
        self._status_md = server.gui.add_markdown(self._status_text())
        for key in KEYS:
            if key.viser_hotkey is None:
                continue
            command = server.gui.add_command(key.description.capitalize(), description=f"key {key.key}",
                                             hotkey=key.viser_hotkey)
            command.on_trigger(self._command_callback(key.action))
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    # ---------------------------------------------------------------- pairing
    def _on_connect(self, client: viser.ClientHandle) -> None:
        studio_client = _studio_client_of(self.server, client.client_id)
        with self._pairs_mutex:
            if studio_client is not None:
                self._pairs[client.client_id] = studio_client

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._pairs_mutex:
            self._pairs.pop(client.client_id, None)
            self._last_notice.pop(client.client_id, None)

    def studio_client(self, viser_client_id: int | None) -> str | None:
        with self._pairs_mutex:
            return self._pairs.get(viser_client_id) if viser_client_id is not None else None

    def _notify(self, client: viser.ClientHandle | None, title: str, body: str) -> None:
        if client is None:
            return
        now = time.monotonic()
        if now - self._last_notice.get(client.client_id, -1e9) < 2.0:
            return
        self._last_notice[client.client_id] = now
        client.add_notification(title=title, body=body, auto_close_seconds=4.0, color="red")

    # ---------------------------------------------------------------- gizmos
    def _gizmo_callback(self, side: str):
        def on_update(event: viser.TransformControlsEvent) -> None:
            studio_client = self.studio_client(event.client_id)
            if not self.lock.may_drive(studio_client):
                self._snap_back(side)
                self._notify(event.client, "Watching", "another browser holds control; take over on the page")
                return
            run = self.control.autonomy
            if self.control.source_name == "policy" and run is not None and run.driver == "policy" \
                    and not self.control.snapshot.source_done:
                try:  # grabbing a gizmo while the policy drives takes over, at once
                    self._actions["takeover"](studio_client)
                except Exception as exc:  # noqa: BLE001 - shown in the 3D view
                    self._notify(event.client, "Takeover", str(exc))
            if self.control.driving_source_name != "gizmo":
                self._snap_back(side)
                self._notify(event.client, "Gizmos inactive",
                             f"the {self.control.source_name} source drives; select 'gizmo' to drag the hands")
                return
            self._dragging[side] = event.phase != "end"
            try:
                self.control.gizmo.set_palm_target(side, np.asarray(event.target.position),
                                                   np.asarray(event.target.wxyz))
            except GizmoTargetError as exc:
                self._notify(event.client, "Gizmo", str(exc))

        return on_update

    def _snap_back(self, side: str) -> None:
        pos, wxyz = self.control.gizmo.palm_pose(side)
        with self.server.atomic():
            self._gizmos[side].position = pos
            self._gizmos[side].wxyz = wxyz

    def _follow_hands(self, site_pos: np.ndarray, site_mat: np.ndarray) -> None:
        """Keep each gizmo on what it drives: the IK target (gizmo source) or the real palm."""
        for k, side in enumerate(ARM_SIDES):
            if self._dragging[side]:
                continue
            if self.control.driving_source_name == "gizmo":
                pos, wxyz = self.control.gizmo.palm_pose(side)
            else:
                pos, wxyz = site_pos[k], matrix_to_wxyz(site_mat[k].reshape(3, 3))
            handle = self._gizmos[side]
            if np.linalg.norm(np.asarray(handle.position) - pos) > 1e-3 or \
                    1.0 - abs(float(np.dot(handle.wxyz, wxyz))) > 1e-5:
                handle.position = pos
                handle.wxyz = wxyz

    # --------------------------------------------------------------- hotkeys
    def _command_callback(self, action: str):
        def on_trigger(event) -> None:
            studio_client = self.studio_client(event.client_id)
            try:
                message = self._actions[action](studio_client)
            except Exception as exc:  # noqa: BLE001 - shown to the operator in the 3D view
                self._notify(event.client, action.replace("_", " "), str(exc))
                return
            if event.client is not None and message:
                event.client.add_notification(title=message, body="", auto_close_seconds=1.5)

        return on_trigger

    # ------------------------------------------------------------------ sync
    def _poses(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        d = self._world.data
        with self._world.lock:
            geom_pos = d.geom_xpos.copy()
            geom_mat = d.geom_xmat.copy()
        return self._place(geom_pos, geom_mat)

    def _place(self, geom_pos: np.ndarray, geom_mat: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        positions: dict[str, np.ndarray] = {}
        wxyzs: dict[str, np.ndarray] = {}
        for name, batch in self._batches.items():
            mats = geom_mat[batch.geom_ids]
            z_axes = mats.reshape(-1, 3, 3)[:, :, 2]
            positions[name] = (geom_pos[batch.geom_ids] + z_axes * batch.offsets_m[:, None]).astype(np.float32)
            wxyzs[name] = _mats_to_wxyz(mats).astype(np.float32)
        return positions, wxyzs

    def show_replay_from(self, poses: Callable[[], tuple[np.ndarray, np.ndarray] | None]) -> None:
        """Draw the geom poses ``poses()`` returns (an episode under review) instead of the live
        world's whenever it returns some; the hand gizmos hide meanwhile."""
        self._replay = poses

    def _set_replaying(self, replaying: bool) -> None:
        if replaying == self._replaying:
            return
        self._replaying = replaying
        for handle in self._gizmos.values():
            handle.visible = not replaying

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="studio-scene", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)

    def _run(self) -> None:
        period_s = 1.0 / self.fps
        next_t = time.perf_counter()
        last_follow = last_status = 0.0
        last_pos = last_mat = None
        d = self._world.data
        while not self._stop.is_set():
            try:
                replayed = self._replay() if self._replay is not None else None
                with self._world.lock:
                    if replayed is None:
                        geom_pos = d.geom_xpos.copy()
                        geom_mat = d.geom_xmat.copy()
                    site_pos = d.site_xpos[self._palm_sites].copy()
                    site_mat = d.site_xmat[self._palm_sites].copy()
                if replayed is not None:
                    geom_pos, geom_mat = replayed
                now = time.perf_counter()
                moved = last_pos is None or not (np.array_equal(geom_pos, last_pos) and np.array_equal(geom_mat, last_mat))
                if moved:  # a robot holding still (or a paused replay) costs no messages
                    positions, wxyzs = self._place(geom_pos, geom_mat)
                    last_pos, last_mat = geom_pos.copy(), geom_mat.copy()
                with self.server.atomic():
                    self._set_replaying(replayed is not None)
                    for name, handle in self._handles.items() if moved else ():
                        handle.batched_positions = positions[name]
                        handle.batched_wxyzs = wxyzs[name]
                    if replayed is None and now - last_follow >= GIZMO_FOLLOW_PERIOD_S:
                        self._follow_hands(site_pos, site_mat)
                        last_follow = now
                if now - last_status >= 0.25 and self._status_md is not None:
                    text = self._status_text()
                    if text != self._status_md.content:
                        self._status_md.content = text
                    last_status = now
                self._count_frame(now)
            except Exception:  # noqa: BLE001 - the view must outlive a bad frame
                log.exception("scene update failed")
            next_t += period_s
            wait = next_t - time.perf_counter()
            if wait < -period_s:
                next_t = time.perf_counter()
            elif wait > 0:
                self._stop.wait(wait)

    def _count_frame(self, now: float) -> None:
        start, frames = self._rate_window
        frames += 1
        if now - start >= 1.0:
            self.updates_per_s = frames / (now - start)
            start, frames = now, 0
        self._rate_window = (start, frames)

    def _status_text(self) -> str:
        try:
            snap = self.control.snapshot
        except Exception:  # noqa: BLE001
            return "starting…"
        mode = snap.observation.impedance_mode.value.upper()
        rec = snap.recording
        rec_text = f"● REC {rec.steps}" + (f"/{rec.max_steps}" if rec.max_steps else "") if rec.recording else "not recording"
        holder = self.lock.holder
        who = f"driven by {holder.label or holder.client_id}" if holder else "control free"
        if snap.autonomy is not None:
            a = snap.autonomy
            if snap.source_done:
                who = "the run has ended (Run on the page starts another)"
            else:
                who = "the policy drives (O: take over)" if a["driver"] == "policy" else "you drive (O: hand back)"
            return f"**Impedance: {mode}** · policy step {a['step']}/{a['steps']} · {a['phase']}  \n{who}"
        if snap.held_for is not None:
            return f"**REVIEW** · {snap.held_for}; the live robot holds still  \nleave review on the page to drive"
        return f"**Impedance: {mode}** · {rec_text}  \nsource: {snap.source} · {who}  \nkeys: H soft/hard · R record · S stop"


def _studio_client_of(server: viser.ViserServer, viser_client_id: int) -> str | None:
    """The studio client id in the path the viser client connected with (see module doc).

    Viser does not expose the connection's request path, so this reads it from the
    websocket server's live connections; if that ever changes, clients stay unpaired and
    may only drive while nobody holds the control lock (the safe side).
    """
    try:
        connection = server._websock_server._live_connections[viser_client_id]  # noqa: SLF001
        path = connection.request.path.partition("?")[0]
    except (AttributeError, KeyError):
        return None
    match = _CLIENT_PATH.match(path)
    return match.group(1) if match else None
