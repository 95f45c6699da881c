"""The live 3D scene: MJCF geoms as batched primitives, gizmo drags through the lock and IK."""

import subprocess
import sys
import time
from types import SimpleNamespace

import httpx
import mujoco
import numpy as np
import pytest

from waiting import poll

from studio.server.runner import StudioServer
from studio.server.scene import build_batches
from studio.server.service import StudioConfig, is_loopback
from studio.sim.world import model_path


@pytest.fixture(scope="module")
def server(studio_server):
    return studio_server


@pytest.fixture()
def api(studio_api):
    return studio_api


def test_every_visible_geom_is_an_instance_and_capsules_get_two_caps():
    model = mujoco.MjModel.from_xml_path(model_path())
    batches = build_batches(model)
    kinds = model.geom_type
    capsules = int(np.sum(kinds == mujoco.mjtGeom.mjGEOM_CAPSULE))
    spheres = int(np.sum(kinds == mujoco.mjtGeom.mjGEOM_SPHERE))
    assert len(batches["box"].geom_ids) == int(np.sum(kinds == mujoco.mjtGeom.mjGEOM_BOX))
    assert len(batches["cylinder"].geom_ids) == int(np.sum(kinds == mujoco.mjtGeom.mjGEOM_CYLINDER)) + capsules
    assert len(batches["sphere"].geom_ids) == spheres + 2 * capsules
    # box instances are scaled to the full box extents
    mattress = model.geom("mattress").id
    row = list(batches["box"].geom_ids).index(mattress)
    np.testing.assert_allclose(batches["box"].scales[row], 2 * model.geom_size[mattress], rtol=1e-6)


def test_scene_instances_sit_where_the_simulation_puts_the_geoms(server):
    scene = server.service.scene
    world = server.service.control.world
    positions, _ = scene._poses()
    with world.lock:
        geom_pos = world.data.geom_xpos.copy()
    boxes = scene._batches["box"]
    np.testing.assert_allclose(positions["box"], geom_pos[boxes.geom_ids], atol=5e-3)
    # a capsule's caps sit at its two ends along its axis
    spheres = scene._batches["sphere"]
    neck = world.model.geom("neck").id
    caps = positions["sphere"][spheres.geom_ids == neck]
    assert caps.shape == (2, 3)
    half = world.model.geom_size[neck, 1]
    np.testing.assert_allclose(np.linalg.norm(caps[0] - caps[1]), 2 * half, atol=5e-3)
    np.testing.assert_allclose(caps.mean(axis=0), geom_pos[neck], atol=5e-3)


def test_the_scene_streams_at_30_fps_or_more(server):
    time.sleep(1.2)
    assert server.service.scene.updates_per_s >= 30.0


def _drag(scene, side, position, wxyz, client_id=None, phase="update"):
    """What viser hands the gizmo callback when a 3D view drags a hand (client_id None = server-side)."""
    event = SimpleNamespace(client=None, client_id=client_id, phase=phase,
                            target=SimpleNamespace(position=np.asarray(position), wxyz=np.asarray(wxyz)))
    scene._gizmo_callback(side)(event)


def test_dragging_a_hand_gizmo_moves_that_arm_through_ik(server, api):
    scene = server.service.scene
    gizmo = server.service.control.gizmo
    before = np.array(api.get("/api/state").json()["joint_targets_rad"])
    pos, wxyz = gizmo.palm_pose("right")
    target = pos + np.array([0.04, 0.06, -0.05])
    _drag(scene, "right", target, wxyz, phase="start")
    _drag(scene, "right", target, wxyz, phase="end")

    def right_arm_moved_to_target():
        after = np.array(api.get("/api/state").json()["joint_targets_rad"])
        reached = np.linalg.norm(server.service.control.world.truth().right_palm_pos_m - target) < 0.02
        return after, np.max(np.abs(after[7:] - before[7:])) > 0.02 and reached

    # the control thread applies the drag within a few steps; a loaded CI box is slower
    after, _ = poll(right_arm_moved_to_target, lambda result: result[1], timeout_s=10.0, period_s=0.1)
    assert np.max(np.abs(after[7:] - before[7:])) > 0.02
    np.testing.assert_allclose(after[:7], before[:7], atol=1e-9)
    truth = server.service.control.world.truth()
    assert np.linalg.norm(truth.right_palm_pos_m - target) < 0.02


def test_a_hand_gizmo_dragged_into_the_mattress_holds_the_hand_on_its_top(server, api):
    scene = server.service.scene
    gizmo = server.service.control.gizmo
    world = server.service.control.world
    before = gizmo.joint_targets_rad
    pos, wxyz = gizmo.palm_pose("left")
    mattress_top_m = world.bed_height_cm / 100.0
    for depth_m in np.arange(0.05, pos[2] - mattress_top_m + 0.10, 0.05):  # a drag straight down, past the top
        _drag(scene, "left", pos - [0.0, 0.0, depth_m], wxyz, phase="update")
    _drag(scene, "left", pos - [0.0, 0.0, depth_m], wxyz, phase="end")
    # where the held targets put the hand, in the world's own model (kinematics only)
    m = world.model
    data = mujoco.MjData(m)
    data.qpos[[m.jnt_qposadr[m.joint(f"left_j{i}").id] for i in range(1, 8)]] = gizmo.joint_targets_rad[:7]
    data.qpos[[m.jnt_qposadr[m.joint(f"right_j{i}").id] for i in range(1, 8)]] = gizmo.joint_targets_rad[7:]
    mujoco.mj_kinematics(m, data)
    gap_m = min(mujoco.mj_geomDistance(m, data, m.geom(f"left_{g}").id, m.geom("mattress").id, 1.0, None)
                for g in ("palm", "fingers", "forearm_geom"))
    gizmo.hold(before)  # the next test starts from the pose this one began at
    assert -0.001 <= gap_m <= 0.02, gap_m


def test_a_drag_from_a_watching_3d_view_is_refused(server, api):
    scene = server.service.scene
    gizmo = server.service.control.gizmo
    api.post("/api/control/take", json={"client_id": "holder-tab", "label": "Holder"})
    try:
        before = gizmo.joint_targets_rad
        pos, wxyz = gizmo.palm_pose("left")
        _drag(scene, "left", pos + [0.0, 0.08, 0.0], wxyz, client_id=12345)  # an unpaired viser client
        np.testing.assert_array_equal(gizmo.joint_targets_rad, before)
        # the gizmo snapped back to the held pose
        np.testing.assert_allclose(scene._gizmos["left"].position, pos, atol=1e-6)
    finally:
        api.post("/api/control/release", json={"client_id": "holder-tab"})


def test_gizmos_are_inactive_while_another_source_drives(server, api):
    scene = server.service.scene
    gizmo = server.service.control.gizmo
    api.post("/api/source", json={"source": "pose_stream"})
    before = gizmo.joint_targets_rad
    pos, wxyz = gizmo.palm_pose("left")
    _drag(scene, "left", pos + [0.0, 0.08, 0.0], wxyz)
    np.testing.assert_array_equal(gizmo.joint_targets_rad, before)


def test_only_loopback_hosts_go_without_a_token(monkeypatch):
    monkeypatch.delenv("STUDIO_TOKEN", raising=False)
    for host in ("127.0.0.1", "127.0.0.5", "::1", "localhost"):
        assert is_loopback(host) and StudioConfig(host=host).resolved_token() is None
    for host in ("0.0.0.0", "192.168.1.20", "::", "studio.example"):
        token = StudioConfig(host=host).resolved_token()
        assert not is_loopback(host) and token and len(token) >= 24
    monkeypatch.setenv("STUDIO_TOKEN", "from-the-environment")
    assert StudioConfig(host="0.0.0.0").resolved_token() == "from-the-environment"


def test_studio_serve_command_runs_and_stops_on_ctrl_c(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "studio", "serve", "--port", "0", "--viser-port", "0",
                             "--data", str(tmp_path / "episodes")], stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        assert line.startswith("studio: serving on http://127.0.0.1:"), line
        url = line.split("serving on ", 1)[1].strip().rstrip("/")
        assert httpx.get(url + "/api/health", timeout=10).json()["ok"] is True
    finally:
        proc.send_signal(subprocess.signal.SIGINT)
        rest = proc.communicate(timeout=30)[1]
    assert proc.returncode == 0
    assert "studio: stopped" in rest and "Traceback" not in rest


def test_studio_serve_refuses_a_bad_bed_height():
    done = subprocess.run([sys.executable, "-m", "studio", "serve", "--bed-height", "90"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "bed height" in done.stderr


def test_stopping_the_server_while_recording_keeps_the_episode(tmp_path):
    from studio.episodes.library import EpisodeLibrary

    data = tmp_path / "episodes"
    srv = StudioServer(StudioConfig(host="127.0.0.1", port=0, viser_port=0, data_dir=data)).start()
    try:
        with httpx.Client(base_url=srv.url, headers=srv.auth_headers(), timeout=15.0) as api:
            episode_id = api.post("/api/record/start", json={"max_steps": None}).json()["episode_id"]
            poll(lambda: api.get("/api/state").json()["recording_state"]["steps"] >= 10, timeout_s=10)
    finally:
        srv.stop()
    with EpisodeLibrary(data) as library:
        episode = library.get(episode_id)
    assert episode.steps >= 10 and episode.status == "complete"
