"""HG-DAgger's training side (``TrainConfig.imitate``, `studio train --imitate operator`): on a
rollout with a takeover only the steps the operator drove are imitated. The episodes are
recorded through the normal recorder by a stand-in source whose commands name a policy
(``sknet``) for some steps and an operator (``gizmo``) for the others, as AutonomousRun's do."""

from __future__ import annotations

import pytest
import torch

from policy.checkpoint import load_checkpoint
from policy.config import TrainConfig
from policy.data import POLICY_DRIVERS, SequenceDataset, load_dataset
from policy.exceptions import EmptySelection
from policy.model.config import ModelConfig
from policy.model.sarnn import prediction_loss
from policy.train import Trainer
from studio.commands.main import main as studio_main
from studio.control.source import CommandSource
from studio.episodes import EpisodeLibrary
from studio.sim.types import Command, Observation
from studio.sim.world import MannequinPlacement, World, WorldConfig
from studio.teleop.scripted import ScriptedDemonstrator
from studio.workflows.demo import record_episode
from policy_support import one_torch_thread  # noqa: F401  (autouse fixture)

STEPS = 30  # recorded per episode
SEQUENCE = 24  # trained per sequence
TAKEOVER = range(8, 17)  # the steps (0-based commands) the operator drives in the takeover rollout
SMALL = ModelConfig(conv_channels=(4, 8))


class TakeoverStandIn(CommandSource):
    """The scripted demonstrator's commands, named as a policy run with a takeover names them:
    ``sknet`` for the policy's steps, ``gizmo`` for the operator's (``operator_steps``)."""

    name = "policy"

    def __init__(self, world: World, seed: int, operator_steps: range) -> None:
        self.inner = ScriptedDemonstrator(world, seed=seed)
        self.operator_steps = operator_steps
        self.issued = 0

    def reset(self, observation: Observation) -> None:
        self.inner.reset(observation)
        self.issued = 0

    def command(self, observation: Observation) -> Command:
        command = self.inner.command(observation)
        driver = "gizmo" if self.issued in self.operator_steps else "sknet"
        self.issued += 1
        return command.model_copy(update={"source": driver})


@pytest.fixture(scope="module")
def library_dir(tmp_path_factory):
    """A takeover rollout (policy, operator, policy), a rollout the policy drove alone and a
    scripted demonstration, 30 steps each, labelled successful."""
    path = tmp_path_factory.mktemp("hg-dagger")
    world = World(WorldConfig(bed_height_cm=65.0))
    sources = [("takeover", lambda: TakeoverStandIn(world, 1, TAKEOVER)),
               ("policy-only", lambda: TakeoverStandIn(world, 2, range(0))),
               ("demonstration", lambda: ScriptedDemonstrator(world, seed=3))]
    try:
        with EpisodeLibrary(path) as library:
            for i, (tag, make) in enumerate(sources):
                placement = MannequinPlacement.sample(10_000 + i)
                observation = world.reset(bed_height_cm=65.0, placement=placement)
                recorded = record_episode(library, world, make(), observation, bed_height_cm=65.0, seed=i,
                                          placement=placement, steps=STEPS, tags=(tag,))
                # 30 steps lift nothing: the checker labels them failed, which selecting by tag leaves
                # out; a reviewer marks them usable, as after a takeover that saved the run
                library.label(recorded.id, success=True)
    finally:
        world.close()
    return path


def _episodes(library_dir) -> dict[str, object]:
    """tag → (summary, episode data)."""
    with EpisodeLibrary(library_dir) as library:
        return {s.labels.tags[0]: (s, library.read(s.id)) for s in library.list()}


def _dataset(library_dir, *tags: str) -> SequenceDataset:
    episodes = _episodes(library_dir)
    with EpisodeLibrary(library_dir) as library:
        return load_dataset(library, [episodes[t][0] for t in tags], sequence_steps=SEQUENCE)


def _trainer(dataset: SequenceDataset, imitate: str = "operator", **fields) -> Trainer:
    fields = {"model": SMALL, "seed": 5, **fields}
    return Trainer(TrainConfig(imitate=imitate, sequence_steps=SEQUENCE, **fields), dataset)


def test_the_mask_is_the_recorded_drivers_policy_steps_out(library_dir):
    episodes = _episodes(library_dir)
    _, takeover = episodes["takeover"]
    # the recording names who drove each step: record step s holds the command in force during it
    assert takeover.drivers[:SEQUENCE] == ["gizmo" if s in TAKEOVER else "sknet" for s in range(SEQUENCE)]
    assert episodes["takeover"][0].source == "policy"
    dataset = _dataset(library_dir, "takeover", "policy-only", "demonstration")
    expected = [[d not in POLICY_DRIVERS for d in episodes[t][1].drivers[:SEQUENCE]]
                for t in ("takeover", "policy-only", "demonstration")]
    assert dataset.imitated.tolist() == expected
    assert not dataset.imitated[1].any() and dataset.imitated[2].all()  # policy alone: none; scripted: all
    batch = dataset.batch([0, 2])
    # the target at index t is step t+1: imitated where the operator's command led to it
    assert torch.equal(batch.next_imitated, dataset.imitated[[0, 2], 1:])


def test_with_imitate_operator_the_policys_steps_pass_no_gradient_and_the_operators_do(library_dir):
    dataset = _dataset(library_dir, "takeover")
    trainer = _trainer(dataset)
    batch = dataset.batch([0])
    weights = trainer.step_weights(batch)
    output = trainer.model(batch.images_left, batch.image_right0, batch.joints)
    output.joints.retain_grad()
    output.images.retain_grad()
    loss = trainer._loss(output, batch, weights)
    loss.joint.backward(retain_graph=True)
    operator = batch.next_imitated[0]
    per_step = output.joints.grad[0].abs().sum(-1)
    assert operator.sum() == len(TAKEOVER) and (~operator).sum() > 0
    assert torch.all(per_step[~operator] == 0.0)  # exactly zero at the policy's steps
    assert torch.all(per_step[operator] > 0.0)
    output.joints.grad = None
    loss.total.backward()  # every term: the image's too
    assert torch.all(output.images.grad[0][~operator] == 0.0)
    assert torch.all(output.images.grad[0][operator].abs().flatten(1).sum(-1) > 0.0)
    assert torch.all(output.joints.grad[0][~operator] == 0.0)
    # the joint term is the plain MSE over the operator's steps alone
    scale = output.joint_scale if output.joint_scale is not None else 1.0
    error = ((output.joints - batch.next_joints) / scale)[0][operator]
    assert float(loss.joint.detach()) == pytest.approx(float(error.detach().pow(2).mean()), rel=1e-5)


def test_imitate_all_is_the_unweighted_loss_and_a_demonstration_trains_alike_either_way(library_dir):
    dataset = _dataset(library_dir, "takeover", "demonstration")
    everything = _trainer(dataset, imitate="all")
    batch = dataset.batch([0, 1])
    assert everything.step_weights(batch) is None  # the default path passes no weights: the code as before
    with torch.no_grad():
        output = everything.model(batch.images_left, batch.image_right0, batch.joints)
        plain = prediction_loss(output, batch.next_images, batch.next_joints, everything.config.loss_weights)
        ones = prediction_loss(output, batch.next_images, batch.next_joints, everything.config.loss_weights,
                               step_weights=torch.ones(batch.next_joints.shape[:2]))
    for name in ("total", "image", "joint", "angle", "torque", "attention"):
        assert float(getattr(ones, name)) == pytest.approx(float(getattr(plain, name)), rel=1e-5), name
    # a scripted demonstration (no policy step) weighs every step under imitate=operator too
    demonstration = _dataset(library_dir, "demonstration")
    losses = [_trainer(demonstration, imitate=mode).validation_loss().total for mode in ("all", "operator")]
    assert losses[1] == pytest.approx(losses[0], rel=1e-5)


def test_a_multi_step_horizon_counts_only_windows_the_operator_drove_throughout(library_dir):
    dataset = _dataset(library_dir, "takeover")
    trainer = _trainer(dataset, model=ModelConfig(conv_channels=(4, 8), joint_horizon=3))
    batch = dataset.batch([0])
    output = trainer.model(batch.images_left, batch.image_right0, batch.joints)
    output.joints_ahead.retain_grad()
    trainer._loss(output, batch, trainer.step_weights(batch)).total.backward()
    operator = batch.next_imitated[0]
    for h in (1, 2):  # J(t+1+h) from inputs at t: the steps t .. t+h all the operator's
        windows = torch.stack([operator[k:len(operator) - h + k] for k in range(h + 1)]).all(0)
        grad = output.joints_ahead.grad[0, :len(windows), h - 1].abs().sum(-1)
        assert torch.all(grad[~windows] == 0.0) and torch.all(grad[windows] > 0.0)


def test_a_rollout_the_policy_drove_alone_takes_no_optimiser_step(library_dir, monkeypatch):
    dataset = _dataset(library_dir, "takeover", "policy-only")
    trainer = _trainer(dataset)
    steps = []
    original = trainer.optimizer.step
    monkeypatch.setattr(trainer.optimizer, "step", lambda *a, **k: (steps.append(1), original(*a, **k)))
    progress = []
    losses = trainer.train_epoch(on_step=lambda step, total: progress.append((step, total)))
    assert len(steps) == 1 and progress == [(1, 2), (2, 2)]  # batch size 1: the takeover's alone
    assert losses.total > 0.0


def test_a_selection_without_an_operators_step_is_refused_in_one_line(library_dir, tmp_path, capsys):
    with pytest.raises(EmptySelection, match="no step of the 1 training episode"):
        _trainer(_dataset(library_dir, "policy-only"))
    policy_only = _episodes(library_dir)["policy-only"][0].id
    code = studio_main(["train", "--data", str(library_dir), "--episodes", policy_only, "--imitate", "operator",
                        "--epochs", "1", "--threads", "1", "--out", str(tmp_path / "run"),
                        "--set", f"sequence_steps={SEQUENCE}", "--set", "model.conv_channels=[4,8]"])
    err = capsys.readouterr().err
    assert code == 2 and "driven by an operator" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()  # nothing written


def test_studio_train_imitate_operator_trains_names_it_and_a_resume_keeps_it(library_dir, tmp_path, capsys):
    run = tmp_path / "hg"
    assert studio_main(["train", "--data", str(library_dir), "--tag", "takeover", "--imitate", "operator",
                        "--epochs", "1", "--threads", "1", "--seed", "2", "--out", str(run),
                        "--set", f"sequence_steps={SEQUENCE}", "--set", "model.conv_channels=[4,8]"]) == 0
    meta = load_checkpoint(run / "last.pt").metadata
    assert meta.train_config.imitate == "operator"
    assert meta.train_episode_ids == (_episodes(library_dir)["takeover"][0].id,)
    assert studio_main(["train", "--resume", "--imitate", "all", "--epochs", "2", "--out", str(run)]) == 2
    assert "--imitate" in capsys.readouterr().err
    assert studio_main(["train", "--resume", "--epochs", "2", "--out", str(run)]) == 0
    resumed = load_checkpoint(run / "last.pt").metadata
    assert resumed.epoch == 2 and resumed.train_config.imitate == "operator"
    assert TrainConfig().imitate == "all"  # the default imitates every step
