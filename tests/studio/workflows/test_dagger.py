"""`studio dagger`: policy rollouts recorded beside the demonstrator's run of the same scene,
trained on with the demonstrator's joints (aligned) as targets; `studio train --init`."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from policy.checkpoint import checkpoint_hash, load_checkpoint, save_checkpoint
from policy.config import TrainConfig
from policy.data import (
    RELABEL_ONLY_TAG,
    EpisodeSelection,
    aligned_target_steps,
    load_dataset,
    select_episodes,
)
from policy.exceptions import CheckpointError, MismatchedEpisodes
from policy.model import ModelConfig
from policy.train import Trainer, train
from studio.commands.main import main as studio_main
from studio.episodes import EpisodeLibrary
from studio.sim.types import Command, ImpedanceMode
from studio.sim.world import MannequinPlacement
from studio.control.source import CommandSource
from studio.workflows.dagger import BlendedSource, RolloutSettings, collect_rollouts
from policy_support import one_torch_thread, two_demonstrations  # noqa: F401  (autouse fixture)


@pytest.fixture(scope="module")
def demonstrations(tmp_path_factory):
    return two_demonstrations(tmp_path_factory.mktemp("dagger-demos"), seed=21)


@pytest.fixture(scope="module")
def checkpoint(demonstrations, tmp_path_factory):
    """An untrained sknet with the demonstrations' bounds (what drives does not matter here)."""
    with EpisodeLibrary(demonstrations) as library:
        dataset = load_dataset(library, library.list())
    torch.manual_seed(0)
    trainer = Trainer(TrainConfig(model=ModelConfig(joint_horizon=2), threads=1), dataset)
    return save_checkpoint(tmp_path_factory.mktemp("dagger-ckpt") / "policy.pt", trainer.model,
                           trainer.metadata(1.0, 1.0))


@pytest.fixture(scope="module")
def collected(demonstrations, checkpoint, tmp_path_factory):
    """The two demonstrations plus one scene collected at 65 cm."""
    data = tmp_path_factory.mktemp("dagger-data")
    with EpisodeLibrary(demonstrations) as source, EpisodeLibrary(data) as library:
        for s in source.list():
            (data / s.file).write_bytes((demonstrations / s.file).read_bytes())
        library.reindex()
        rollouts = collect_rollouts(checkpoint, library, RolloutSettings(bed_heights_cm=(65.0,), rollouts_per_height=1,
                                                                          beta=0.5, seed=3))
    return data, rollouts


def test_alignment_asks_a_late_rollout_for_the_step_after_its_nearest_demonstrated_state():
    path = np.linspace(0.0, 1.0, 100)[:, None] * np.ones((1, 14))
    on_time = aligned_target_steps(path, path)
    assert on_time.tolist() == list(range(100))  # on the path it is the time-indexed target
    late = np.concatenate([np.repeat(path[:1], 5, axis=0), path[:-5]])  # five steps behind
    index = aligned_target_steps(late, path)
    assert index[50] == 45  # state 49 is demonstrated state 44: the target is 45, not 50
    stalled = np.repeat(path[:1], 100, axis=0)  # never moves: the target lags by the search window at most
    assert aligned_target_steps(stalled, path, window_steps=10)[60] == 59 - 10 + 1


def test_a_correction_gain_pulls_an_offset_rollout_back_to_the_path_that_many_times_harder():
    """realigned(..., correction_gain=g): the demonstrator's next step plus (g − 1) × (its
    nearest state − the rollout's state); g = 1 is the demonstrator's step as it is."""
    from types import SimpleNamespace

    from policy.data import realigned

    steps = 40
    path = np.linspace(0.0, 0.4, steps)[:, None] * np.ones((1, 14))
    offset = np.zeros(14)
    offset[3] = 0.03  # the rollout runs 0.03 rad off the path in one joint
    images = np.zeros((steps, 4, 4, 3), dtype=np.uint8)

    def episode(angles):
        return SimpleNamespace(joint_angles_rad=angles, joint_torques_nm=np.zeros_like(angles),
                               images_left=images, images_right=images, metadata=None)

    rollout, demonstration = episode(path + offset), episode(path)
    plain = realigned(rollout, demonstration, steps).joint_angles_rad
    np.testing.assert_allclose(plain[1:30], path[1:30], atol=1e-12)  # nearest to state t: path t; target t + 1
    stronger = realigned(rollout, demonstration, steps, correction_gain=3.0).joint_angles_rad
    np.testing.assert_allclose(stronger[1:] - plain[1:], np.tile(-2 * offset, (steps - 1, 1)), atol=1e-12)
    np.testing.assert_array_equal(stronger[0], plain[0])  # the first state has no state before it


def test_training_reads_relabelled_targets_with_the_correction_gain_and_demonstrations_as_they_are(collected):
    data, rollouts = collected
    with EpisodeLibrary(data) as library:
        train, _ = select_episodes(library, EpisodeSelection())
        plain = load_dataset(library, train)
        stronger = load_dataset(library, train, bounds=plain.bounds, correction_gain=2.0)
    rollout = [s.id for s in train].index(rollouts[0].rollout_id)
    moved = (stronger.target_joints - plain.target_joints).abs().amax(dim=(1, 2))
    assert moved[rollout] > 1e-3  # the rollout's targets pulled harder toward the path
    assert all(moved[i] == 0 for i in range(len(train)) if i != rollout)  # demonstrations untouched
    torch.testing.assert_close(stronger.joints, plain.joints)  # inputs untouched


class _Constant(CommandSource):
    def __init__(self, value: float, mode: ImpedanceMode) -> None:
        self.value, self.mode, self.calls = value, mode, 0

    def command(self, observation) -> Command:
        self.calls += 1
        return Command.from_array(np.full(14, self.value), self.mode, "x")


def test_the_blended_command_is_beta_of_the_demonstrator_in_hard_mode():
    demonstrator, policy = _Constant(1.0, ImpedanceMode.SOFT), _Constant(-1.0, ImpedanceMode.HARD)
    command = BlendedSource(demonstrator, policy, beta=0.25).command(None)
    assert np.allclose(command.joint_targets_rad, 0.25 * 1.0 + 0.75 * -1.0)
    assert command.impedance_mode == ImpedanceMode.HARD and command.source == "dagger"
    assert demonstrator.calls == policy.calls == 1  # the policy steps even when beta is 1 or 0


def test_noise_pushes_the_rollout_off_and_leaves_the_demonstration_as_it_was(checkpoint, tmp_path, monkeypatch):
    """With --noise-rad the rollout's joints leave where the same scene goes without it (pushed
    as asked, seeded by the scene); the demonstrator's episode of the scene is the same either
    way, and the report says the noise."""
    import studio.teleop.perturbed as perturbed

    built = []

    class Recorded(perturbed.CommandNoise):
        def __init__(self, std_rad, tau_s, seed):
            built.append((std_rad, tau_s, seed))
            super().__init__(std_rad, tau_s, seed)

    monkeypatch.setattr(perturbed, "CommandNoise", Recorded)
    runs = {}
    for name, noise_rad in (("plain", 0.0), ("pushed", 0.05)):
        with EpisodeLibrary(tmp_path / name) as library:
            settings = RolloutSettings(bed_heights_cm=(65.0,), rollouts_per_height=1, beta=1.0, seed=2,
                                       noise_rad=noise_rad, noise_tau_s=0.3)
            (scene,) = collect_rollouts(checkpoint, library, settings, steps=40)
            runs[name] = (scene, library.read(scene.rollout_id), library.read(scene.demonstration_id))
    (plain, plain_rollout, plain_demo), (pushed, pushed_rollout, pushed_demo) = runs["plain"], runs["pushed"]
    np.testing.assert_array_equal(pushed_demo.joint_angles_rad, plain_demo.joint_angles_rad)
    gap = np.abs(pushed_rollout.joint_angles_rad - plain_rollout.joint_angles_rad).max(axis=1)
    assert gap[0] < 0.05 and gap[20:].min() > 0.01  # one small push at first, then pushed off by a sizeable share
    assert (plain.noise_rad, plain.noise_tau_s) == (0.0, None) and (pushed.noise_rad, pushed.noise_tau_s) == (0.05, 0.3)
    assert built == [(0.05, 0.3, pushed.seed)]  # only the pushed scene, with its own seed


def test_a_rollout_is_driven_with_the_drive_settings_it_reports(checkpoint, tmp_path):
    """--torque-feedforward right reaches the rollout's policy: its right arm's commands differ
    from the same scene driven without it (its left arm's first command does not), and the
    report says so."""
    runs = {}
    for lead in ("none", "right"):
        with EpisodeLibrary(tmp_path / lead) as library:
            settings = RolloutSettings(bed_heights_cm=(65.0,), rollouts_per_height=1, beta=0.0, seed=2,
                                       torque_feedforward=lead)
            (scene,) = collect_rollouts(checkpoint, library, settings, steps=30)
            runs[lead] = (scene, library.read(scene.rollout_id).commanded_angles_rad)
    (plain, plain_commands), (led, led_commands) = runs["none"], runs["right"]
    assert plain.drive.torque_feedforward == "none" and led.drive.torque_feedforward == "right"
    assert np.abs(led_commands[:, 7:] - plain_commands[:, 7:]).max() > 1e-4
    # the first command's left arm is the same (later the policy reads the right arm's other state)
    np.testing.assert_allclose(led_commands[0, :7], plain_commands[0, :7], atol=1e-9)


def test_a_scene_records_the_demonstration_and_the_rollout_that_it_relabels(collected, checkpoint):
    data, [scene] = collected
    with EpisodeLibrary(data) as library:
        rollout, demonstration = library.get(scene.rollout_id), library.get(scene.demonstration_id)
        assert rollout.source == "dagger" and rollout.model_hash == checkpoint_hash(checkpoint)
        assert set(rollout.labels.tags) == {"dagger", f"relabel:{demonstration.id}"}
        assert demonstration.source == "scripted" and demonstration.labels.tags == (RELABEL_ONLY_TAG,)
        assert rollout.steps == demonstration.steps == 260
        assert rollout.bed_height_cm == demonstration.bed_height_cm == 65.0 and rollout.seed == demonstration.seed
        assert scene.demonstration_success and demonstration.labels.success
        # the same scene: both start from the same state, then the untrained policy pulls the rollout away
        a, b = library.read(rollout.id), library.read(demonstration.id)
        first_gap = np.abs(a.joint_angles_rad[0] - b.joint_angles_rad[0]).max()
        assert first_gap < 0.1 and np.abs(a.joint_angles_rad[-1] - b.joint_angles_rad[-1]).max() > 3 * first_gap


def test_training_takes_the_rollout_with_the_demonstrators_aligned_joints_but_not_the_demonstration(collected):
    data, [scene] = collected
    with EpisodeLibrary(data) as library:
        library.label(scene.rollout_id, success=False)  # a failed rollout still teaches the demonstrator's joints
        train_set, _ = select_episodes(library, EpisodeSelection())
        ids = [s.id for s in train_set]
        assert scene.rollout_id in ids and scene.demonstration_id not in ids and len(ids) == 3
        named, _ = select_episodes(library, EpisodeSelection(ids=(scene.demonstration_id,)))
        assert [s.id for s in named] == [scene.demonstration_id]  # named by id it is taken
        dataset = load_dataset(library, train_set)
        rollout, demonstration = library.read(scene.rollout_id), library.read(scene.demonstration_id)
    assert dataset.relabelled == 1
    row = ids.index(scene.rollout_id)
    index = aligned_target_steps(rollout.joint_angles_rad[:260], demonstration.joint_angles_rad[:260])
    expected = dataset.bounds.normalise(demonstration.joint_angles_rad[index], demonstration.joint_torques_nm[index])
    torch.testing.assert_close(dataset.target_joints[row], torch.from_numpy(expected))
    own = dataset.bounds.normalise(rollout.joint_angles_rad[:260], rollout.joint_torques_nm[:260])
    torch.testing.assert_close(dataset.joints[row], torch.from_numpy(own))
    demo_rows = [i for i in range(len(ids)) if i != row]
    torch.testing.assert_close(dataset.target_joints[demo_rows], dataset.joints[demo_rows])


def test_a_rollout_whose_demonstration_is_gone_is_a_clear_error(collected):
    data, [scene] = collected
    with EpisodeLibrary(data) as library:
        library.delete(scene.demonstration_id)
        try:
            with pytest.raises(MismatchedEpisodes, match=f"relabelled by {scene.demonstration_id}.*restore it"):
                load_dataset(library, [library.get(scene.rollout_id)])
        finally:
            library.restore(scene.demonstration_id)


def test_init_starts_from_the_checkpoints_weights_bounds_and_architecture(collected, checkpoint, tmp_path):
    """Weights moved off the seed-0 initialisation and a data set whose own bounds differ, so
    only loading the init reproduces them."""
    data, _ = collected
    start = load_checkpoint(checkpoint)
    generator = torch.Generator().manual_seed(5)
    moved = {k: v + 0.01 * torch.randn(v.shape, generator=generator) if v.is_floating_point() else v
             for k, v in start.state_dict.items()}
    model = start.build_model()
    model.load_state_dict(moved)
    init = save_checkpoint(tmp_path / "moved.pt", model, start.metadata)
    config = TrainConfig(data_dir=str(data), epochs=1, learning_rate=1e-9, threads=1, snapshot_every=0,
                         init_checkpoint=str(init))
    result = train(config, tmp_path / "run")
    after = load_checkpoint(result.last_checkpoint)
    assert after.metadata.model.joint_horizon == 2  # the init's, not the config's default of 1
    assert after.metadata.bounds == start.metadata.bounds
    with EpisodeLibrary(data) as library:  # (the rollout widens them: fitted afresh they would differ)
        assert load_dataset(library, select_episodes(library, EpisodeSelection())[0]).bounds != start.metadata.bounds
    for name, weight in moved.items():
        torch.testing.assert_close(after.state_dict[name], weight, atol=1e-6, rtol=0)


def test_init_refuses_an_architecture_the_other_settings_do_not_allow(demonstrations, tmp_path):
    with EpisodeLibrary(demonstrations) as library:
        dataset = load_dataset(library, library.list())
    trainer = Trainer(TrainConfig(model=ModelConfig(joint_prediction="change"), threads=1), dataset)
    init = save_checkpoint(tmp_path / "change.pt", trainer.model, trainer.metadata(1.0, 1.0))
    config = TrainConfig(data_dir=str(demonstrations), epochs=1, joint_input_mix=0.8, init_checkpoint=str(init))
    with pytest.raises(CheckpointError, match="cannot start from .*change.pt: .*absolute joint head"):
        train(config, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_an_interrupted_rollout_is_kept_marked_failed_and_not_linked(collected, checkpoint, monkeypatch):
    data, _ = collected
    calls = {"n": 0}
    original = BlendedSource.command

    def failing(self, observation):
        calls["n"] += 1
        if calls["n"] > 10:
            raise RuntimeError("policy crashed")
        return original(self, observation)

    monkeypatch.setattr(BlendedSource, "command", failing)
    with EpisodeLibrary(data) as library:
        before = {s.id for s in library.list()}
        with pytest.raises(RuntimeError, match="policy crashed"):
            collect_rollouts(checkpoint, library, RolloutSettings(bed_heights_cm=(62.0,), rollouts_per_height=1))
        new = [s for s in library.list() if s.id not in before]
        demonstration = next(s for s in new if s.source == "scripted")
        rollout = next(s for s in new if s.source == "dagger")
        assert demonstration.steps == 260 and demonstration.labels.tags == (RELABEL_ONLY_TAG,)
        assert rollout.steps == 10 and rollout.labels.success is False and rollout.labels.tags == ("dagger",)
        assert "interrupted at step 10" in rollout.labels.notes
        train_ids = {s.id for s in select_episodes(library, EpisodeSelection())[0]}
        assert rollout.id not in train_ids and demonstration.id not in train_ids
        for s in new:
            library.delete(s.id)


def test_wider_scenes_lay_the_mannequin_as_far_off_as_asked_and_record_where(checkpoint, tmp_path):
    """--placement-cm scales each scene's seeded displacement; the episodes' metadata says where it lay."""
    from studio.evaluation.scenes import trial_seed

    with EpisodeLibrary(tmp_path / "wide") as library:
        scenes = collect_rollouts(checkpoint, library, RolloutSettings(bed_heights_cm=(65.0,), rollouts_per_height=2,
                                                                        beta=0.0, seed=5, placement_xy_m=0.05), steps=5)
        for k, scene in enumerate(scenes):
            seed = trial_seed(5, 65.0, k)
            wide, usual = MannequinPlacement.sample(seed, xy_m=0.05), MannequinPlacement.sample(seed)
            assert abs(wide.dx_m) == pytest.approx(abs(usual.dx_m) * 5 / 3)  # the same draw, 5/3 as far
            for episode in (library.get(scene.rollout_id), library.get(scene.demonstration_id)):
                metadata = library.read(episode.id).metadata
                assert (metadata.placement_dx_m, metadata.placement_dy_m) == pytest.approx((wide.dx_m, wide.dy_m))


def test_along_body_scenes_are_each_heights_first_draws_that_lie_that_far_off(checkpoint, tmp_path):
    """--min-along-cm skips the seeded draws with the mannequin nearer nominal along the body
    than asked and takes the next; the episodes lie where those draws put them."""
    from studio.evaluation.scenes import trial_seed

    draws = [trial_seed(5, 65.0, k) for k in range(40)]
    far = [seed for seed in draws if abs(MannequinPlacement.sample(seed, xy_m=0.04).dx_m) >= 0.025][:2]
    assert far != draws[:2]  # the filter has something to skip at this seed
    with EpisodeLibrary(tmp_path / "along") as library:
        scenes = collect_rollouts(checkpoint, library, RolloutSettings(bed_heights_cm=(65.0,), rollouts_per_height=2,
                                                                        beta=0.0, seed=5, placement_xy_m=0.04,
                                                                        min_along_body_m=0.025), steps=5)
        assert [scene.seed for scene in scenes] == far  # drawn in the ±4 cm asked, not the default ±3
        for scene in scenes:
            metadata = library.read(scene.rollout_id).metadata
            assert abs(metadata.placement_dx_m) >= 0.025
            assert metadata.placement_dx_m == pytest.approx(MannequinPlacement.sample(scene.seed, xy_m=0.04).dx_m)
    assert RolloutSettings(placement_xy_m=0.045, min_along_body_m=0.036).min_along_body_m == 0.036  # the limit passes
    with pytest.raises(ValueError, match="at most"):  # every draw lies at nominal: it would draw forever
        RolloutSettings(placement_xy_m=0.0, min_along_body_m=1e-10)


def test_one_sided_along_body_scenes_lie_toward_the_side_asked(checkpoint, tmp_path):
    """--along-side head keeps only the far draws with the mannequin toward the bed's head end (dx < 0),
    feet only those toward its foot end; each is the first such draws, in order."""
    from studio.evaluation.scenes import trial_seed

    dx_m = {seed: MannequinPlacement.sample(seed).dx_m for seed in (trial_seed(6, 59.0, k) for k in range(80))}
    toward_head = [seed for seed, dx in dx_m.items() if dx <= -0.02][:2]
    toward_feet = [seed for seed, dx in dx_m.items() if dx >= 0.02][:2]
    either = [seed for seed, dx in dx_m.items() if abs(dx) >= 0.02][:2]
    assert toward_head != either and toward_feet != either  # one side's filter has draws to skip at this seed
    for side, expected in (("head", toward_head), ("feet", toward_feet)):
        settings = RolloutSettings(bed_heights_cm=(59.0,), rollouts_per_height=2, beta=0.0, seed=6,
                                   min_along_body_m=0.02, along_side=side)
        assert settings.scene_seeds(59.0) == expected
    with EpisodeLibrary(tmp_path / "head") as library:
        scenes = collect_rollouts(checkpoint, library, RolloutSettings(bed_heights_cm=(59.0,), rollouts_per_height=2,
                                                                        beta=0.0, seed=6, min_along_body_m=0.02,
                                                                        along_side="head"), steps=5)
        assert [scene.seed for scene in scenes] == toward_head
        for scene in scenes:
            assert library.read(scene.rollout_id).metadata.placement_dx_m <= -0.02
    with pytest.raises(ValueError):
        RolloutSettings(along_side="up")


def test_dagger_cli_records_scenes_and_refuses_bad_settings(collected, checkpoint, tmp_path, capsys):
    data, _ = collected
    with EpisodeLibrary(data) as library:
        before = len(library.list())
    assert studio_main(["dagger", "--checkpoint", str(checkpoint), "--data", str(data), "--bed-heights", "59",
                        "--rollouts", "1", "--beta", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["rollouts"] == 1 and report["scenes"][0]["beta"] == 1.0
    assert report["rollout_reaching"] == 1  # beta 1 executes the demonstrator's joints (in hard mode)
    with EpisodeLibrary(data) as library:
        assert len(library.list()) == before + 2
    assert studio_main(["dagger", "--checkpoint", str(checkpoint), "--data", str(tmp_path / "head"), "--bed-heights",
                        "59", "--rollouts", "1", "--beta", "1", "--min-along-cm", "2", "--along-side", "head",
                        "--json"]) == 0
    (scene,) = json.loads(capsys.readouterr().out)["scenes"]
    head_end = RolloutSettings(bed_heights_cm=(59.0,), rollouts_per_height=1, seed=0, min_along_body_m=0.02,
                               along_side="head")
    assert scene["seed"] == head_end.scene_seeds(59.0)[0]  # the option reaches the draw
    assert MannequinPlacement.sample(scene["seed"]).dx_m <= -0.02
    assert studio_main(["dagger", "--checkpoint", str(checkpoint), "--data", str(tmp_path / "pushed"), "--bed-heights",
                        "59", "--rollouts", "1", "--beta", "1", "--noise-rad", "0.03", "--noise-tau-s", "0.2",
                        "--json"]) == 0
    (scene,) = json.loads(capsys.readouterr().out)["scenes"]
    assert (scene["noise_rad"], scene["noise_tau_s"]) == (0.03, 0.2)  # both options reach the settings
    assert studio_main(["dagger", "--checkpoint", str(checkpoint), "--data", str(tmp_path / "led"), "--bed-heights",
                        "59", "--rollouts", "1", "--beta", "1", "--torque-feedforward", "right", "--json"]) == 0
    (scene,) = json.loads(capsys.readouterr().out)["scenes"]
    assert scene["drive"] == {"velocity_feedforward": True, "temporal_ensemble": None, "torque_feedforward": "right"}
    for args, message in ((["--beta", "1.5"], "--beta"), (["--rollouts", "0"], "--rollouts"),
                          (["--bed-heights", "20"], "--bed-heights"), (["--placement-cm", "6"], "--placement-cm must be within 0-5 cm, got 6"),
                          (["--placement-cm", "-1"], "--placement-cm"), (["--placement-cm", "nan"], "--placement-cm"),
                          (["--min-along-cm", "2.5"], "at most 0.8"), (["--min-along-cm", "-1"], "--min-along-cm"),
                          (["--min-along-cm", "nan"], "--min-along-cm"),
                          (["--placement-cm", "2", "--min-along-cm", "1.7"], "--min-along-cm"),
                          (["--noise-rad", "-0.01"], "--noise-rad"), (["--noise-rad", "0.5"], "--noise-rad"),
                          (["--noise-rad", "nan"], "--noise-rad"), (["--noise-tau-s", "0"], "--noise-tau-s"),
                          (["--noise-tau-s", "nan"], "--noise-tau-s"), (["--noise-tau-s", "10"], "--noise-tau-s"),
                          (["--temporal-ensemble", "inf"], "--temporal-ensemble"),
                          (["--temporal-ensemble", "nan"], "--temporal-ensemble")):
        assert studio_main(["dagger", "--checkpoint", str(checkpoint), "--data", str(tmp_path / "new"), *args]) == 2
        assert message in capsys.readouterr().err
    assert studio_main(["dagger", "--checkpoint", str(tmp_path / "missing.pt"), "--data", str(tmp_path / "new")]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert studio_main(["dagger", "--checkpoint", str(tmp_path / "junk.pt"), "--data", str(tmp_path / "new")]) == 2
    assert "junk.pt" in capsys.readouterr().err
    with pytest.raises(SystemExit) as refused:  # argparse's own refusal: usage and exit status 2
        studio_main(["dagger", "--checkpoint", str(checkpoint), "--data", str(tmp_path / "new"), "--along-side", "up"])
    assert refused.value.code == 2 and "--along-side" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()  # nothing was created for a refused command
