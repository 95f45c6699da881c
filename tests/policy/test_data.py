"""The dataset on real recorded episodes: compensation, bounds, images, selection, errors."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from policy.data import (
    COMPENSATED_LEFT_JOINTS,
    SEQUENCE_STEPS,
    Augmentation,
    Augmenter,
    EpisodeSelection,
    NormalisationBounds,
    SequenceDataset,
    compensate_angles,
    compensation_coefficients_rad_per_nm,
    load_dataset,
    select_episodes,
)
from policy.exceptions import EmptySelection, MismatchedEpisodes
from studio.sim.impedance import joint_gains
from studio.episodes import EpisodeLibrary
from studio.workflows.demo import record_scripted_episodes
from studio.sim.types import ImpedanceMode


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """Three scripted demonstrations (59, 65, 71 cm) recorded exactly as `studio demo` does."""
    lib = EpisodeLibrary(tmp_path_factory.mktemp("policy-data"))
    record_scripted_episodes(lib, 3, seed=11)
    yield lib
    lib.close()


@pytest.fixture(scope="module")
def dataset(library):
    return load_dataset(library, library.list())


def test_compensation_coefficients_are_one_over_hard_stiffness_at_left_1_4_6():
    c = compensation_coefficients_rad_per_nm()
    k_hard, _ = joint_gains(ImpedanceMode.HARD)
    for j in range(1, 8):
        expected = 1.0 / k_hard[j - 1] if j in COMPENSATED_LEFT_JOINTS else 0.0
        assert c[j - 1] == pytest.approx(expected)
    assert np.all(c[7:] == 0.0)  # right arm untouched
    # the same order of magnitude as the paper's 0.001 rad/N·m, from our gains
    assert 0.001 < c[0] < c[3] < c[5] < 0.05


def test_compensation_applied_on_the_right_joints(library, dataset):
    episode = library.read(dataset.episode_ids[0])
    angles, torques = dataset.bounds.denormalise(dataset.joints[0].numpy())
    raw_angles = episode.joint_angles_rad[:SEQUENCE_STEPS]
    raw_torques = episode.joint_torques_nm[:SEQUENCE_STEPS]
    c = compensation_coefficients_rad_per_nm()
    np.testing.assert_allclose(torques, raw_torques, atol=1e-4)
    np.testing.assert_allclose(angles, raw_angles + c * raw_torques, atol=1e-5)
    moved = [j - 1 for j in COMPENSATED_LEFT_JOINTS]
    assert np.abs(angles[:, moved] - raw_angles[:, moved]).max() > 1e-3  # the lift loads these joints
    untouched = [i for i in range(14) if i not in moved]
    np.testing.assert_allclose(angles[:, untouched], raw_angles[:, untouched], atol=1e-5)


def test_compensating_every_joint_uses_each_joints_hard_stiffness(library):
    c = compensation_coefficients_rad_per_nm("all")
    k_hard, _ = joint_gains(ImpedanceMode.HARD)
    np.testing.assert_allclose(c, 1.0 / k_hard)  # left j1..j7, right j1..j7
    ds = load_dataset(library, library.list()[:1], compensation="all")
    assert ds.bounds.compensation_rad_per_nm == tuple(c)  # what run time will apply
    episode = library.read(ds.episode_ids[0])
    angles, _ = ds.bounds.denormalise(ds.joints[0].numpy())
    raw = episode.joint_angles_rad[:SEQUENCE_STEPS] + c * episode.joint_torques_nm[:SEQUENCE_STEPS]
    np.testing.assert_allclose(angles, raw, atol=1e-5)


def test_compensated_angles_track_the_command_better_in_hard_mode(library):
    """The sign is right: q + c·τ is closer to what the controller was told to hold."""
    episode = library.read(library.list()[0].id)
    hard = episode.impedance_mode == "hard"
    c = compensation_coefficients_rad_per_nm()
    cols = [j - 1 for j in COMPENSATED_LEFT_JOINTS]
    q, tau, cmd = (a[hard][:, cols] for a in (episode.joint_angles_rad, episode.joint_torques_nm,
                                               episode.commanded_angles_rad))
    raw_error = np.abs(cmd - q).mean()
    compensated_error = np.abs(cmd - (q + c[cols] * tau)).mean()
    assert compensated_error < 0.7 * raw_error


def test_training_joints_are_min_max_normalised_to_unit_range(dataset):
    j = dataset.joints.numpy().reshape(-1, 28)
    moving = j.max(0) - j.min(0) > 0.5  # channels that moved more than their floor span
    assert moving.sum() >= 10
    np.testing.assert_allclose(j.min(0)[moving], 0.0, atol=1e-5)
    np.testing.assert_allclose(j.max(0)[moving], 1.0, atol=1e-5)
    assert j.min() >= -1e-5 and j.max() <= 1 + 1e-5


def test_bounds_round_trip_through_json_and_back(dataset):
    bounds = dataset.bounds
    again = NormalisationBounds.model_validate_json(bounds.model_dump_json())
    assert again == bounds
    rng = np.random.default_rng(0)
    angles, torques = rng.uniform(-1, 1, (5, 14)), rng.normal(0, 3, (5, 14))
    back_angles, back_torques = again.denormalise(again.normalise(angles, torques))
    np.testing.assert_allclose(back_torques, torques, atol=1e-4)
    np.testing.assert_allclose(back_angles, angles + compensation_coefficients_rad_per_nm() * torques, atol=1e-4)


def test_validation_uses_the_training_bounds(library, dataset):
    other = load_dataset(library, library.list()[:1], bounds=dataset.bounds)
    assert other.bounds == dataset.bounds
    alone = load_dataset(library, library.list()[:1])
    assert alone.bounds != dataset.bounds


def test_images_are_divided_by_255_and_right_image_is_the_first_frame(library, dataset):
    episode = library.read(dataset.episode_ids[1])
    batch = dataset.batch([1])
    assert batch.images_left.shape == (1, SEQUENCE_STEPS - 1, 3, 64, 64)
    np.testing.assert_allclose(batch.images_left[0, 5].permute(1, 2, 0).numpy(), episode.images_left[5] / 255.0,
                               atol=1e-6)
    np.testing.assert_allclose(batch.next_images[0, 5].permute(1, 2, 0).numpy(), episode.images_left[6] / 255.0,
                               atol=1e-6)
    np.testing.assert_allclose(batch.image_right0[0].permute(1, 2, 0).numpy(), episode.images_right[0] / 255.0,
                               atol=1e-6)
    assert batch.next_joints.shape == (1, SEQUENCE_STEPS - 1, 28)
    torch.testing.assert_close(batch.next_joints[0, :-1], batch.joints[0, 1:])


def test_sequences_are_260_steps_and_longer_episodes_are_cut(library):
    episodes = [library.read(s.id) for s in library.list()[:2]]
    ds = SequenceDataset(episodes, sequence_steps=200)
    assert ds.joints.shape == (2, 200, 28) and ds.images_left.shape == (2, 200, 64, 64, 3)
    assert SEQUENCE_STEPS == 260


def test_augmentation_changes_inputs_only(dataset):
    clean = dataset.batch([0, 1])
    settings = Augmentation()
    noisy = dataset.batch([0, 1], Augmenter(settings, torch.Generator().manual_seed(5)))
    assert (noisy.images_left - clean.images_left).abs().mean() > 0.005
    joint_noise = noisy.joints - clean.joints
    assert joint_noise.std() == pytest.approx(settings.joint_noise_std, rel=0.1)
    assert (noisy.image_right0 - clean.image_right0).abs().mean() > 0.005
    torch.testing.assert_close(noisy.next_images, clean.next_images)
    torch.testing.assert_close(noisy.next_joints, clean.next_joints)
    assert noisy.images_left.min() >= 0 and noisy.images_left.max() <= 1


def test_per_step_noise_reaches_the_input_but_not_the_prior(dataset):
    clean = dataset.batch([0])
    noisy = dataset.batch([0], Augmenter(Augmentation(), torch.Generator().manual_seed(5)))
    assert (noisy.joints - clean.joints).abs().max() > 0
    torch.testing.assert_close(noisy.prior_joints, clean.joints)


def test_angle_drift_is_a_slow_offset_shared_by_input_and_prior(dataset):
    settings = Augmentation(joint_noise_std=0.0, angle_drift_std=0.02, angle_drift_steps=20.0)
    clean = dataset.batch([0, 1, 2])
    drifted = dataset.batch([0, 1, 2], Augmenter(settings, torch.Generator().manual_seed(3)))
    offset = drifted.joints - clean.joints
    torch.testing.assert_close(drifted.prior_joints, drifted.joints)
    angles, torques = offset[..., :14], offset[..., 14:]
    assert torch.all(torques == 0)  # torques are read, not placed
    assert angles.std() == pytest.approx(0.02, rel=0.25)
    lag1 = (angles[:, 1:] * angles[:, :-1]).mean() / angles.var()
    assert lag1 > 0.9  # slow: a place the arm is at for a while, not noise
    torch.testing.assert_close(drifted.next_joints, clean.next_joints)


def test_step_scale_is_the_rms_step_of_each_channel(dataset):
    scale = dataset.step_scale()
    steps = dataset.joints[:, 1:] - dataset.joints[:, :-1]
    assert scale.shape == (28,)
    assert torch.all(scale >= 1e-3)
    moving = steps.pow(2).mean(dim=(0, 1)).sqrt() > 1e-3
    torch.testing.assert_close(scale[moving], steps.pow(2).mean(dim=(0, 1)).sqrt()[moving])


def test_data_hash_depends_on_the_content(library, dataset):
    again = load_dataset(library, library.list())
    assert again.data_hash == dataset.data_hash and len(dataset.data_hash) == 64
    fewer = load_dataset(library, library.list()[:2])
    assert fewer.data_hash != dataset.data_hash


def test_selection_by_split_success_and_tags(library):
    first, second, third = library.list()
    assert all(s.labels.success for s in (first, second, third))  # `studio demo` judged them
    library.label(first.id, split="validation")
    library.label(second.id, success=False)
    library.label(third.id, tags=("good",), success=None)
    try:
        train, validation = select_episodes(library, EpisodeSelection())
        assert [s.id for s in train] == [third.id] and [s.id for s in validation] == [first.id]
        train, _ = select_episodes(library, EpisodeSelection(ids=(second.id, third.id)))
        assert [s.id for s in train] == [second.id, third.id]  # named ids are taken even if labelled failed
        train, _ = select_episodes(library, EpisodeSelection(tags=("good",)))
        assert [s.id for s in train] == [third.id]
        with pytest.raises(EmptySelection, match="no training episodes"):
            select_episodes(library, EpisodeSelection(success_only=True))
        with pytest.raises(EmptySelection):
            select_episodes(library, EpisodeSelection(source="gizmo"))
    finally:
        library.label(first.id, split=None)
        library.label(second.id, success=True)
        library.label(third.id, tags=(), success=True)


def test_test_split_episodes_are_held_out_from_training_and_validation(library):
    first, second, third = library.list()
    library.label(first.id, split="test")
    library.label(second.id, split="validation")
    try:
        train, validation = select_episodes(library, EpisodeSelection())
        assert [s.id for s in train] == [third.id] and [s.id for s in validation] == [second.id]
        for selection in (EpisodeSelection(ids=(first.id, third.id)), EpisodeSelection(validation_ids=(first.id,))):
            with pytest.raises(EmptySelection, match=f"{first.id} are held out for testing"):
                select_episodes(library, selection)
    finally:
        library.label(first.id, split=None)
        library.label(second.id, split=None)


def test_empty_selection_is_a_clear_error(tmp_path):
    with EpisodeLibrary(tmp_path) as empty:
        with pytest.raises(EmptySelection, match="studio demo"):
            select_episodes(empty, EpisodeSelection())
    with pytest.raises(EmptySelection):
        SequenceDataset([])


def _fake(steps: int, size: int = 64, joints: int = 14):
    rng = np.random.default_rng(steps)
    return SimpleNamespace(
        images_left=rng.integers(0, 255, (steps, size, size, 3), dtype=np.uint8),
        images_right=rng.integers(0, 255, (steps, size, size, 3), dtype=np.uint8),
        joint_angles_rad=rng.normal(size=(steps, joints)), joint_torques_nm=rng.normal(size=(steps, joints)),
        metadata=SimpleNamespace(episode_id=f"fake-{steps}-{size}"))


def test_mismatched_episodes_are_clear_errors():
    with pytest.raises(MismatchedEpisodes, match="fake-100-64 has 100 steps; sequences need 260"):
        SequenceDataset([_fake(260), _fake(100)])
    with pytest.raises(MismatchedEpisodes, match="images are 32x32"):
        SequenceDataset([_fake(260), _fake(261, size=32)])
    with pytest.raises(MismatchedEpisodes, match="expected 14 joint"):
        SequenceDataset([_fake(260, joints=7)])


def test_a_relabelled_episode_learns_the_targets_joints_from_its_own_inputs(library):
    """DAgger relabelling: the inputs (images, J) stay the rollout's, J(t+1) comes from the
    episode that relabels it; an episode without a relabelling keeps its own next J."""
    first, second, third = [library.read(s.id) for s in library.list()]
    plain = SequenceDataset([first, second])
    relabelled = SequenceDataset([first, second], joint_targets=[third, None])
    assert relabelled.relabelled == 1 and plain.relabelled == 0
    batch = relabelled.batch([0, 1])
    expected = relabelled.bounds.normalise(third.joint_angles_rad[:SEQUENCE_STEPS], third.joint_torques_nm[:SEQUENCE_STEPS])
    torch.testing.assert_close(batch.next_joints[0], torch.from_numpy(expected[1:]))
    own = relabelled.bounds.normalise(first.joint_angles_rad[:SEQUENCE_STEPS], first.joint_torques_nm[:SEQUENCE_STEPS])
    torch.testing.assert_close(batch.joints[0], torch.from_numpy(own[:-1]))
    torch.testing.assert_close(batch.next_joints[1], relabelled.joints[1, 1:])
    torch.testing.assert_close(batch.next_images[0], plain.batch([0]).next_images[0])  # the image target is its own
    # the bounds cover the targets too, and the change unit is target minus input
    assert float(relabelled.target_joints.min()) >= -1e-9 and float(relabelled.target_joints.max()) <= 1.0 + 1e-9
    outside = plain.bounds.normalise(third.joint_angles_rad[:SEQUENCE_STEPS], third.joint_torques_nm[:SEQUENCE_STEPS])
    assert outside.min() < -1e-6 or outside.max() > 1.0 + 1e-6  # so the check above needs the targets fitted
    steps = relabelled.target_joints[:, 1:] - relabelled.joints[:, :-1]
    moving = steps.pow(2).mean(dim=(0, 1)).sqrt() > 1e-3
    torch.testing.assert_close(relabelled.step_scale()[moving], steps.pow(2).mean(dim=(0, 1)).sqrt()[moving])
    assert relabelled.data_hash != plain.data_hash
    assert SequenceDataset([first, second], joint_targets=[None, None]).data_hash == plain.data_hash


def test_a_bad_relabelling_is_a_clear_error(library):
    first = library.read(library.list()[0].id)
    with pytest.raises(MismatchedEpisodes, match=r"\(target\) has 100 steps"):
        SequenceDataset([first], joint_targets=[_fake(100)])
    with pytest.raises(ValueError, match="2 joint targets for 1 episodes"):
        SequenceDataset([first], joint_targets=[None, None])


def test_hard_mode_replay_of_compensated_demonstration_succeeds(library):
    """The premise of compensation (paper §IV-B): a soft-mode demonstration's compensated
    angles, commanded open loop in hard mode — what a perfect policy would output — still
    reach without pressing (< 1 N·m at the wrist) and lift the upper body."""
    from studio.control.loop import ControlLoop
    from studio.evaluation.success import Trajectory, judge
    from studio.sim import World, WorldConfig
    from studio.sim.types import Command
    from studio.sim.world import MannequinPlacement
    from studio.control.source import CommandSource

    summary = library.list()[0]
    episode = library.read(summary.id)
    targets = compensate_angles(episode.joint_angles_rad, episode.joint_torques_nm,
                                compensation_coefficients_rad_per_nm())

    class Replay(CommandSource):
        name = "replay"

        def __init__(self) -> None:
            self.k = 0

        def reset(self, observation) -> None:
            self.k = 0

        def command(self, observation) -> Command:
            self.k += 1
            return Command.from_array(targets[min(self.k, len(targets) - 1)], ImpedanceMode.HARD, self.name)

    meta = episode.metadata
    world = World(WorldConfig())
    try:
        obs = world.reset(bed_height_cm=summary.bed_height_cm,
                          placement=MannequinPlacement(dx_m=meta.placement_dx_m, dy_m=meta.placement_dy_m,
                                                       dyaw_rad=meta.placement_dyaw_rad))
        source, loop, trajectory = Replay(), ControlLoop(world, obs), Trajectory()
        source.reset(obs)
        for _ in range(SEQUENCE_STEPS):
            loop.step(source)
            trajectory.append(loop.observation, world.truth())
    finally:
        world.close()
    verdict = judge(trajectory)
    assert verdict.reaching_success and verdict.lifting_success, verdict.reasons
