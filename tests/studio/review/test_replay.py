"""Replay poses every geom as the live world had it: robot by forward kinematics of the
recorded joints, mannequin from its recorded body poses, old files with the mannequin at rest."""

from __future__ import annotations

import copy

import numpy as np
import pytest

import studio  # noqa: F401  (MUJOCO_GL)
import mujoco

from studio.recording import read_episode
from studio.review import ReplayError, ReplayKinematics, episode_replay
from studio.sim.world import World, WorldConfig

EXACT_M = 1e-6


def test_replayed_geom_poses_equal_the_live_worlds_at_recorded_steps(live_run):
    data = read_episode(live_run.path, images=False)
    kin = ReplayKinematics.for_episode(data.metadata)
    replay = episode_replay(data, kin)
    assert len(live_run.geoms) >= 5
    for row, (live_xpos, live_xmat) in live_run.geoms.items():
        xpos, xmat = kin.geom_poses(data.joint_angles_rad[row], data.mannequin_positions_m[row],
                                    data.mannequin_wxyz[row], data.mannequin_bodies)
        assert xpos.shape == live_xpos.shape and xmat.shape == live_xmat.shape
        np.testing.assert_allclose(xpos, live_xpos, rtol=0, atol=EXACT_M, err_msg=f"geom positions at row {row}")
        np.testing.assert_allclose(xmat, live_xmat, rtol=0, atol=EXACT_M, err_msg=f"geom rotations at row {row}")
        frame_xpos, frame_xmat = replay.frame(row)  # float32 storage: still well inside a micrometre
        np.testing.assert_allclose(frame_xpos, live_xpos, rtol=0, atol=EXACT_M)
        np.testing.assert_allclose(frame_xmat, live_xmat, rtol=0, atol=EXACT_M)
    # the captured rows span the lift: the mannequin really moved between them
    neck = kin.model.geom("neck").id
    assert np.ptp([xpos[neck, 2] for xpos, _ in live_run.geoms.values()]) > 0.03


def test_an_episode_replay_holds_every_step_as_read_only_float32_arrays(live_run):
    data = read_episode(live_run.path, images=False)
    replay = episode_replay(data)
    ngeom = ReplayKinematics(live_run.bed_height_cm).ngeom
    assert replay.geom_xpos.shape == (data.steps, ngeom, 3) and replay.geom_xpos.dtype == np.float32
    assert replay.geom_xmat.shape == (data.steps, ngeom, 9) and replay.geom_xmat.dtype == np.float32
    assert replay.mannequin_recorded and replay.bed_height_cm == live_run.bed_height_cm
    assert np.array_equal(replay.step, data.step) and replay.steps == data.steps
    with pytest.raises(ValueError):
        replay.geom_xpos[0, 0, 0] = 1.0
    with pytest.raises(ReplayError, match="not in the replay"):
        replay.frame(data.steps)


def test_a_file_without_body_poses_replays_with_the_mannequin_where_a_reset_lays_it(live_run, old_file):
    old, new = read_episode(old_file, images=False), read_episode(live_run.path, images=False)
    assert old.mannequin_bodies is None and old.mannequin_positions_m is None and old.mannequin_wxyz is None
    assert old.steps == new.steps and np.array_equal(old.joint_angles_rad, new.joint_angles_rad)
    kin = ReplayKinematics.for_episode(old.metadata)
    replay = episode_replay(old, kin)
    assert not replay.mannequin_recorded

    # a world reset at the episode's bed height and placement, independently of the replay
    world = World(WorldConfig(bed_height_cm=live_run.bed_height_cm, render=False))
    world.reset(placement=live_run.placement)
    rest = copy.copy(world.data)
    mujoco.mj_forward(world.model, rest)
    world.close()
    mannequin = kin.mannequin_geoms
    assert len(mannequin) == 14  # pelvis, torso, 4 arm parts, neck, head, 2 thighs, 2 shins, 2 feet
    for row in (0, old.steps // 2, old.steps - 1):
        xpos, xmat = replay.frame(row)
        np.testing.assert_allclose(xpos[mannequin], rest.geom_xpos[mannequin], rtol=0, atol=EXACT_M)
        np.testing.assert_allclose(xmat[mannequin], rest.geom_xmat[mannequin], rtol=0, atol=EXACT_M)
    # the robot still moves as recorded
    robot = np.setdiff1d(np.arange(kin.ngeom), mannequin)
    recorded = episode_replay(new)
    np.testing.assert_array_equal(replay.geom_xpos[:, robot], recorded.geom_xpos[:, robot])


def test_joint_angles_that_do_not_fit_are_refused_in_one_line():
    kin = ReplayKinematics(62.0)
    with pytest.raises(ReplayError, match="expected 14 finite joint angles, got shape \\(13,\\)"):
        kin.geom_poses(np.zeros(13))
    with pytest.raises(ReplayError, match="lack the bodies"):
        kin.geom_poses(np.zeros(14), np.zeros((1, 3)), np.tile([1.0, 0, 0, 0], (1, 1)), ["mannequin_pelvis"])
