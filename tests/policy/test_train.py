"""`studio train` on real demo episodes: run folder, JSONL log, loadable checkpoint, resume,
seeds, clear errors; and a short closed-loop `studio eval` of the checkpoint it wrote."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from policy.checkpoint import load_checkpoint
from policy.config import TrainConfig
from policy.data import SequenceDataset, load_dataset
from policy.exceptions import CheckpointError, MismatchedEpisodes
from policy.model.config import ModelConfig
from policy.train import Trainer, read_log
from studio import __version__
from studio.commands.main import main as studio_main
from studio.episodes import EpisodeLibrary
from policy_support import one_torch_thread, two_demonstrations  # noqa: F401  (autouse fixture)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    """Two scripted demonstrations recorded as `studio demo` records them."""
    return two_demonstrations(tmp_path_factory.mktemp("policy-train-data"), seed=21)


@pytest.fixture(scope="module")
def trained(data_dir, tmp_path_factory):
    """`studio train --model sknet --epochs 2` on the two episodes."""
    run_dir = tmp_path_factory.mktemp("runs") / "sknet"
    code = studio_main(["train", "--model", "sknet", "--epochs", "2", "--data", str(data_dir),
                        "--out", str(run_dir), "--seed", "3", "--threads", "1"])
    assert code == 0
    return run_dir


def test_two_epoch_training_writes_a_loadable_checkpoint(trained, data_dir):
    checkpoint = load_checkpoint(trained / "best.pt")
    meta = checkpoint.metadata
    assert meta.model.kind == "sknet"
    assert meta.software_version == __version__
    assert len(meta.data_hash) == 64 and len(meta.train_episode_ids) == 2
    assert meta.validation_source == "train"  # no episode is labelled split=validation
    assert len(meta.bounds.angle_min_rad) == 14 and meta.bounds.compensation_rad_per_nm[0] > 0
    assert meta.train_config.seed == 3 and meta.train_config.data_dir == str(data_dir)
    assert meta.train_config.threads == 1
    model = checkpoint.build_model()
    assert sum(p.numel() for p in model.parameters()) > 10_000
    assert (trained / "last.pt").is_file() and (trained / "config.json").is_file()


def test_the_log_has_one_json_row_per_epoch(trained):
    lines = (trained / "log.jsonl").read_text().splitlines()
    rows = [json.loads(line) for line in lines]
    assert [r["epoch"] for r in rows] == [1, 2]
    for r in rows:
        assert {"train_loss", "validation_loss", "epoch_s", "elapsed_s", "eta_s", "time", "best"} <= set(r)
        assert r["train_loss"] > 0 and r["epoch_s"] > 0
    assert rows[-1]["validation_loss"] is not None and rows[-1]["eta_s"] == 0
    # no episode is labelled validation: the row says its "validation" loss is the training sequences'
    assert rows[-1]["validation_source"] == "train"
    assert read_log(trained)[-1].epoch == 2


def test_resume_continues_from_the_last_epoch(trained, tmp_path):
    import shutil

    run = tmp_path / "resumed"
    shutil.copytree(trained, run)
    before = load_checkpoint(run / "last.pt")
    assert studio_main(["train", "--resume", "--epochs", "3", "--out", str(run)]) == 0
    rows = read_log(run)
    assert [r.epoch for r in rows] == [1, 2, 3]
    after = load_checkpoint(run / "last.pt")
    assert after.metadata.epoch == 3 and after.metadata.data_hash == before.metadata.data_hash
    assert rows[2].elapsed_s > rows[1].elapsed_s


def test_an_existing_run_is_not_overwritten_without_resume(trained, capsys):
    assert studio_main(["train", "--epochs", "1", "--out", str(trained)]) == 2
    err = capsys.readouterr().err
    assert "holds a training run already" in err and "--resume" in err and len(err.strip().splitlines()) == 1


def test_training_options_reach_the_run_config(data_dir, tmp_path):
    """model.joint_prediction, compensation, augmentation.angle_drift_std and .joint_noise_std, snapshot_every,
    loss_weights.angle_channels and .palm and relabel_correction_gain (--set) land in config.json and the
    checkpoint (the palm term in the log, in cm²); the snapshot is a loadable checkpoint of its epoch."""
    run_dir = tmp_path / "change"
    code = studio_main(["train", "--epochs", "1", "--data", str(data_dir), "--out", str(run_dir), "--threads", "1",
                        "--set", "model.joint_prediction=change", "--set", "compensation=all",
                        "--set", "augmentation.angle_drift_std=0.01", "--set", "augmentation.joint_noise_std=0.002",
                        "--set", "snapshot_every=1", "--set", "lr_schedule=constant",
                        "--set", "loss_weights.angle_channels=[" + ",".join(["3"] + ["1"] * 13) + "]",
                        "--set", "loss_weights.palm=0.02", "--set", "relabel_correction_gain=1.5"])
    assert code == 0
    snapshot = load_checkpoint(run_dir / "epoch_0001.pt")
    assert snapshot.metadata.epoch == 1 and snapshot.resume == {}  # weights only, not for --resume
    config = TrainConfig.model_validate_json((run_dir / "config.json").read_text())
    assert config.model.joint_prediction == "change" and config.compensation == "all"
    assert config.augmentation.angle_drift_std == 0.01 and config.augmentation.joint_noise_std == 0.002
    assert config.snapshot_every == 1 and config.lr_schedule == "constant"
    assert config.loss_weights.angle_channels == (3.0,) + (1.0,) * 13 and config.loss_weights.palm == 0.02
    assert config.relabel_correction_gain == 1.5
    row = read_log(run_dir)[-1]
    assert row.train_palm_loss_cm2 > 0 and row.validation_palm_loss_cm2 > 0
    checkpoint = load_checkpoint(run_dir / "best.pt")
    assert all(c > 0 for c in checkpoint.metadata.bounds.compensation_rad_per_nm)  # every joint compensated
    model = checkpoint.build_model()
    assert not torch.all(model.joint_step_scale == 1.0)  # the step unit came from the data


def test_input_mixing_attention_and_right_point_options_reach_the_run_and_the_model(data_dir, tmp_path, capsys, monkeypatch):
    from policy.model.sarnn import SARNN

    mixes = []
    stepped = SARNN._mixed_recurrence

    def recording(self, visual, joints, state, mix):
        mixes.append(mix)
        return stepped(self, visual, joints, state, mix)

    monkeypatch.setattr(SARNN, "_mixed_recurrence", recording)
    run_dir = tmp_path / "mixed"
    code = studio_main(["train", "--epochs", "1", "--data", str(data_dir), "--out", str(run_dir), "--threads", "1",
                        "--set", "joint_input_mix=0.8", "--set", "model.temperature=0.05",
                        "--set", "model.joint_horizon=4", "--set", "model.attention_points=3",
                        "--set", "model.right_point_norm=true", "--set", "snapshot_every=0"])
    assert code == 0
    config = TrainConfig.model_validate_json((run_dir / "config.json").read_text())
    assert config.joint_input_mix == 0.8
    assert mixes and set(mixes) == {0.8}  # training stepped the mixed recurrence (validation stays teacher-forced)
    model = load_checkpoint(run_dir / "best.pt").build_model()
    assert model.spatial_softmax.temperature == 0.05 and model.config.joint_horizon == 4
    assert model.config.attention_points == 3 and model.point_head.out_features == 6
    assert model.config.right_point_norm
    with EpisodeLibrary(data_dir) as library:  # its statistics are those of the clean training right images
        clean = load_dataset(library, library.list()).batch([0, 1]).image_right0
    with torch.no_grad():
        points = model.attention_points(clean, right=True).reshape(2, -1)
    assert torch.allclose(model.right_point_mean, points.mean(dim=0), atol=2e-3)
    for bad, says in ((["joint_input_mix=0"], "joint_input_mix"),
                      (["joint_input_mix=0.8", "model.joint_prediction=change"], "absolute joint head"),
                      (["model.temperature=-1"], "temperature"),
                      (["model.attention_points=0"], "attention_points"),
                      (["model.joint_horizon=3", "model.joint_prediction=velocity"], "absolute joint head"),
                      (["loss_weights.angle_channels=[1,2,3]"], "needs 14 weights"),
                      (["loss_weights.angle_channels=[" + ",".join(["-1"] + ["1"] * 13) + "]"], "angle_channels"),
                      (["loss_weights.palm=-0.1"], "setting loss_weights.palm"),
                      (["loss_weights.palm=nan"], "setting loss_weights.palm"),
                      (["relabel_correction_gain=-1"], "relabel_correction_gain")):
        sets = [arg for setting in bad for arg in ("--set", setting)]
        assert studio_main(["train", "--data", str(data_dir), "--out", str(tmp_path / "bad"), *sets]) == 2
        err = capsys.readouterr().err
        assert says in err and len(err.strip().splitlines()) == 1
    # a value that is not what the setting takes: one line naming the setting and what it expected
    assert studio_main(["train", "--data", str(data_dir), "--out", str(tmp_path / "bad"),
                        "--set", "loss_weights.angle_channels=1,x"]) == 2
    err = capsys.readouterr().err
    assert "loss_weights.angle_channels" in err and "valid tuple" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()


def test_train_errors_are_one_line(tmp_path, capsys):
    # a mistyped data folder is refused, and not made
    assert studio_main(["train", "--data", str(tmp_path / "typo"), "--out", str(tmp_path / "run")]) == 2
    assert "data folder" in capsys.readouterr().err and not (tmp_path / "typo").exists()
    (tmp_path / "empty").mkdir()
    assert studio_main(["train", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "run")]) == 2
    assert "no training episodes" in capsys.readouterr().err
    assert studio_main(["train", "--data", str(tmp_path / "empty"), "--episodes", "nope", "--out",
                        str(tmp_path / "run")]) == 2
    assert "nope" in capsys.readouterr().err
    assert studio_main(["train", "--resume", "--out", str(tmp_path / "nothing")]) == 2
    assert "nothing to resume" in capsys.readouterr().err
    assert studio_main(["train", "--epochs", "0", "--out", str(tmp_path / "run")]) == 2
    assert "epochs" in capsys.readouterr().err
    assert studio_main(["train", "--set", "augmentation.right_dx_noise_cm=-1", "--out", str(tmp_path / "run")]) == 2
    assert "right_dx_noise_cm" in capsys.readouterr().err


def test_right_dx_noise_on_too_few_scenes_is_refused_in_one_line(data_dir, tmp_path, capsys):
    # two demonstrations: too few placements to fit how the right points move along the body
    assert studio_main(["train", "--data", str(data_dir), "--out", str(tmp_path / "run"), "--epochs", "1",
                        "--threads", "1", "--set", "augmentation.right_dx_noise_cm=2"]) == 2
    err = capsys.readouterr().err
    assert "different places along the body" in err and "Traceback" not in err


def test_a_file_that_is_not_a_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(bad)
    torch.save({"something": 1}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a studio policy checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    torch.save({"format": "studio-policy/1", "metadata_json": "{}", "state_dict": {}}, tmp_path / "old.pt")
    with pytest.raises(CheckpointError, match="another studio version.*train it again"):
        load_checkpoint(tmp_path / "old.pt")


def _short_dataset(data_dir) -> SequenceDataset:
    with EpisodeLibrary(data_dir) as library:
        return SequenceDataset([library.read(s.id) for s in library.list()], sequence_steps=24)


def test_the_dataset_carries_each_episodes_mannequin_placement_from_its_metadata(data_dir):
    import math

    with EpisodeLibrary(data_dir) as library:
        episodes = [library.read(s.id) for s in library.list()]
    dataset = SequenceDataset(episodes, sequence_steps=24)
    for row, episode in zip(dataset.placement_cm.tolist(), episodes):
        m = episode.metadata
        assert row == pytest.approx([100 * m.placement_dx_m, 100 * m.placement_dy_m,
                                     math.degrees(m.placement_dyaw_rad)], abs=1e-5)
    assert dataset.placement_cm[0, 0] != dataset.placement_cm[1, 0]  # the two scenes lie differently
    assert dataset.batch([1, 0]).placement_cm.tolist() == dataset.placement_cm[[1, 0]].tolist()


def test_the_placement_term_teaches_the_state_where_the_mannequin_lies(data_dir):
    """Trained on the placement term alone, the readout of the LSTM state tells the two
    scenes apart: its error falls far below the best a readout ignoring the state can do
    (predicting the mean placement) — the visual path learned to carry the placement."""
    from policy.model.sarnn import PLACEMENT_READOUT_LR_FACTOR, LossWeights

    dataset = _short_dataset(data_dir)
    only = LossWeights(image=0.0, angle=0.0, torque=0.0, attention=0.0, placement=1.0)
    trainer = Trainer(TrainConfig(batch_size=2, sequence_steps=24, learning_rate=3e-3, loss_weights=only,
                                  model=ModelConfig(conv_channels=(4, 8))), dataset)
    head_before = trainer.model.joint_head.weight.detach().clone()
    # 100 epochs: the error plateaus before it falls, for longer on some recordings (with the
    # demonstrator's descent moved toward the head, 0.18 of the mean predictor's at 60 epochs; at
    # 100 under 0.02 with the descent before and after the move)
    for _ in range(100):
        trainer.train_epoch()
    ignoring_the_state = (dataset.placement_cm - dataset.placement_cm.mean(0)).pow(2).sum(-1).mean().item()
    assert trainer.evaluate(dataset).placement < 0.1 * ignoring_the_state
    assert torch.equal(trainer.model.joint_head.weight, head_before)  # the term does not touch the heads
    model_rate, readout_rate = (g["lr"] for g in trainer.optimizer.param_groups)
    assert readout_rate == pytest.approx(PLACEMENT_READOUT_LR_FACTOR * model_rate)  # the fresh readout learns faster


def test_a_point_skip_trains_at_its_own_faster_rate_and_the_rest_of_the_model_at_the_runs(data_dir):
    from policy.model.sarnn import POINT_SKIP_LR_FACTOR

    dataset = _short_dataset(data_dir)
    config = TrainConfig(sequence_steps=24, model=ModelConfig(conv_channels=(4, 8), point_skip=True))
    trainer = Trainer(config, dataset)
    trainer.train_epoch()
    main, skip = trainer.optimizer.param_groups
    assert skip["params"] == list(trainer.model.point_skip.parameters())
    assert len(main["params"]) + len(skip["params"]) == len(list(trainer.model.parameters()))  # each once
    assert skip["lr"] == pytest.approx(POINT_SKIP_LR_FACTOR * main["lr"])
    assert trainer.model.point_skip.weight.abs().max() > 0  # it left zero
    resumed = Trainer(config, dataset)  # a resumed run keeps the two rates
    resumed.restore(trainer.model.state_dict(), trainer.resume_state(1.0))
    resumed.train_epoch()
    main, skip = resumed.optimizer.param_groups
    assert skip["lr"] == pytest.approx(POINT_SKIP_LR_FACTOR * main["lr"])


def test_restoring_a_run_restores_its_placement_readout_and_a_run_saved_before_it_still_resumes(data_dir):
    from policy.model.sarnn import PLACEMENT_READOUT_LR_FACTOR, LossWeights

    dataset = _short_dataset(data_dir)
    small = ModelConfig(conv_channels=(4, 8))
    config = TrainConfig(sequence_steps=24, loss_weights=LossWeights(placement=0.05), model=small)
    trainer = Trainer(config, dataset)
    trainer.train_epoch()
    fresh = Trainer(config, dataset)  # the same seed: the readout as it was before the epoch
    assert not torch.equal(fresh.placement_readout.linear.weight, trainer.placement_readout.linear.weight)
    fresh.restore(trainer.model.state_dict(), trainer.resume_state(1.0))
    assert torch.equal(fresh.placement_readout.linear.weight, trainer.placement_readout.linear.weight)
    fresh.train_epoch()
    model_rate, readout_rate = (g["lr"] for g in fresh.optimizer.param_groups)
    assert readout_rate == pytest.approx(PLACEMENT_READOUT_LR_FACTOR * model_rate)
    # a last.pt written before the readout existed: no readout entry, no lr_factor in its one group
    plain_config = TrainConfig(sequence_steps=24, model=small)
    plain = Trainer(plain_config, dataset)
    plain.train_epoch()
    old = plain.resume_state(1.0)
    del old["placement_readout"]
    for group in old["optimizer"]["param_groups"]:
        del group["lr_factor"]
    again = Trainer(plain_config, dataset)
    again.restore(plain.model.state_dict(), old)
    again.train_epoch()
    assert again.optimizer.param_groups[0]["lr"] == pytest.approx(again.learning_rate(1))


def test_a_placement_loss_run_logs_the_term_resumes_its_readout_and_saves_a_plain_policy(data_dir, tmp_path, capsys):
    run_dir = tmp_path / "placement"
    args = ["train", "--data", str(data_dir), "--out", str(run_dir), "--threads", "1", "--set", "loss_weights.placement=0.05"]
    assert studio_main([*args, "--epochs", "1"]) == 0
    config = TrainConfig.model_validate_json((run_dir / "config.json").read_text())
    assert config.loss_weights.placement == 0.05
    row = read_log(run_dir)[-1]
    assert row.train_placement_loss_cm2 > 0 and row.validation_placement_loss_cm2 > 0
    last = load_checkpoint(run_dir / "last.pt")
    assert set(last.resume["placement_readout"]) == {"linear.weight", "linear.bias"}
    plain = ModelConfig(image_size_px=last.metadata.model.image_size_px)
    from policy.model.sarnn import SARNN

    assert set(load_checkpoint(run_dir / "best.pt").state_dict) == set(SARNN(plain).state_dict())  # no readout
    assert studio_main(["train", "--resume", "--epochs", "2", "--out", str(run_dir)]) == 0
    assert [r.epoch for r in read_log(run_dir)] == [1, 2]
    for bad in ("-0.1", "nan"):
        assert studio_main(["train", "--data", str(data_dir), "--out", str(tmp_path / "bad"),
                            "--set", f"loss_weights.placement={bad}"]) == 2
        assert "setting loss_weights.placement" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_the_same_seed_trains_the_same_model(data_dir):
    dataset = _short_dataset(data_dir)

    def losses(seed: int) -> list[float]:
        trainer = Trainer(TrainConfig(seed=seed, batch_size=1, sequence_steps=24,
                                      model=ModelConfig(conv_channels=(4, 8))), dataset)
        return [trainer.train_epoch().total for _ in range(2)]

    assert losses(1) == losses(1)
    assert losses(1) != losses(2)


def test_training_lowers_the_loss_on_real_episodes(data_dir):
    dataset = _short_dataset(data_dir)
    trainer = Trainer(TrainConfig(batch_size=1, sequence_steps=24, learning_rate=3e-3), dataset)
    first = trainer.validation_loss().total
    for _ in range(15):
        trainer.train_epoch()
    assert trainer.validation_loss().total < 0.5 * first


def test_the_cosine_schedule_falls_from_the_set_rate_to_its_final_fraction(data_dir):
    dataset = _short_dataset(data_dir)
    config = TrainConfig(epochs=5, learning_rate=1e-3, lr_final_fraction=0.1, sequence_steps=24,
                         model=ModelConfig(conv_channels=(4, 8)))
    trainer = Trainer(config, dataset)
    rates = [trainer.learning_rate(e) for e in range(5)]
    assert rates[0] == pytest.approx(1e-3) and rates[-1] == pytest.approx(1e-4)
    assert all(a > b for a, b in zip(rates, rates[1:]))
    trainer.train_epoch()
    trainer.train_epoch()  # the optimiser steps at the rate of the epoch it is in
    assert trainer.optimizer.param_groups[0]["lr"] == pytest.approx(rates[1])
    flat = Trainer(config.model_copy(update={"lr_schedule": "constant"}), dataset)
    assert {flat.learning_rate(e) for e in range(5)} == {1e-3}


def test_resuming_to_more_epochs_keeps_the_schedule_at_its_final_rate(data_dir):
    from policy.train import _resumed_config

    dataset = _short_dataset(data_dir)
    saved = TrainConfig(epochs=5, learning_rate=1e-3, lr_final_fraction=0.1, sequence_steps=24,
                        model=ModelConfig(conv_channels=(4, 8)))
    longer = _resumed_config(TrainConfig.model_validate_json(saved.model_dump_json()), 9)
    assert longer.epochs == 9 and longer.lr_schedule == "cosine" and longer.lr_schedule_epochs == 5
    trainer = Trainer(longer, dataset)
    assert [trainer.learning_rate(e) for e in (4, 6, 8)] == pytest.approx([1e-4] * 3)
    # a run saved before schedules existed resumes at its constant rate
    old = saved.model_dump(mode="json")
    del old["lr_schedule"], old["lr_final_fraction"], old["lr_schedule_epochs"]
    assert _resumed_config(TrainConfig.model_validate(old), 9).lr_schedule == "constant"


def test_a_short_closed_loop_eval_of_the_checkpoint_prints_the_json_table(trained):
    proc = subprocess.run([sys.executable, "-m", "studio", "eval", "--checkpoint", str(trained / "best.pt"),
                           "--trials", "1", "--bed-heights", "62", "--steps", "12", "--workers", "1", "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["policy"] == "sknet"
    (row,) = out["results"]
    assert set(row) == {"bed_height_cm", "known", "trials", "reaching_success", "lifting_success"}
    assert row["bed_height_cm"] == 62 and row["known"] is False and row["trials"] == 1


def test_an_ensemble_of_one_checkpoint_twice_drives_exactly_as_the_checkpoint_and_bad_ensembles_are_refused(
        trained, tmp_path, capsys):
    best = str(trained / "best.pt")
    common = ["eval", "--trials", "1", "--bed-heights", "62", "--steps", "12", "--workers", "1", "--json"]
    assert studio_main([*common, "--checkpoint", best, "--trials-out", str(tmp_path / "one.jsonl")]) == 0
    assert studio_main([*common, "--checkpoint", best, "--ensemble", best,
                        "--trials-out", str(tmp_path / "two.jsonl")]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["policy"] == "sknet"
    one, two = (json.loads((tmp_path / f"{n}.jsonl").read_text()) for n in ("one", "two"))
    from policy.infer import EnsembleSource
    from studio.evaluation.runner import PolicySpec, make_source

    source = make_source(PolicySpec(kind="checkpoint", checkpoint=best, ensemble=(best,)), None, 0)
    assert isinstance(source, EnsembleSource) and len(source.members) == 2  # the spec's ensemble drives
    assert source.members[0].runner is not source.members[1].runner  # each its own state
    assert one["left_hand_height_m"] == two["left_hand_height_m"] and one["wrist_torque_nm"] == two["wrist_torque_nm"]
    baseline = tmp_path / "baseline"
    assert studio_main(["train", "--model", "baseline", "--epochs", "1", "--data",
                        load_checkpoint(best).metadata.train_config.data_dir, "--out", str(baseline),
                        "--threads", "1"]) == 0
    capsys.readouterr()
    for args, says in ((["--policy", "scripted", "--ensemble", best], "needs --checkpoint"),
                       (["--checkpoint", best, "--ensemble", str(tmp_path / "missing.pt")], "not found"),
                       (["--checkpoint", best, "--ensemble", str(baseline / "best.pt")], "must match")):
        assert studio_main([*common, *args]) == 2
        assert says in capsys.readouterr().err


def test_the_thread_chooser_settles_on_the_faster_setting_and_re_probes():
    from policy.train import ThreadChooser

    chooser = ThreadChooser(probe_every=5)
    chooser.candidates = [2, 1]  # as on a 2-core machine
    timings = {2: 10.0, 1: 4.0}  # all-core epochs stall on shared cores
    used = []
    for _ in range(12):
        used.append(chooser.choose())
        chooser.record(timings[chooser.current])
    assert used[:3] == [2, 2, 1]  # warm-up, then one counted epoch of each
    assert used.count(1) == 8 and 2 in used[4:]  # mostly the faster one, the other re-tried now and then
    assert ThreadChooser(fixed=3).candidates == [3]


def _drift_sq(state: dict, start: dict, model) -> float:
    """Σ (θ − θ_start)² over ``model``'s parameters (not its buffers), from two state dicts."""
    return sum(float((state[name] - start[name]).pow(2).sum()) for name, _ in model.named_parameters())


def test_an_anchored_fine_tune_stays_nearer_its_start_weights_than_a_free_one(data_dir):
    """The L2-SP pull (anchor_weight): from the same start, seed and data, the anchored run's
    weights end far nearer the start's; with the prediction terms off, the pull alone walks
    weights that were moved away back toward the start."""
    from policy.model.sarnn import LossWeights

    dataset = _short_dataset(data_dir)
    small = ModelConfig(conv_channels=(4, 8))
    start = Trainer(TrainConfig(sequence_steps=24, model=small), dataset).model.state_dict()

    def drift_after_training(weight: float) -> float:
        config = TrainConfig(sequence_steps=24, model=small, learning_rate=3e-3, init_checkpoint="start.pt",
                             anchor_weight=weight)
        trainer = Trainer(config, dataset)
        trainer.model.load_state_dict(start)
        trainer.set_anchor(start)
        assert trainer.anchor_drift_sq() == 0.0
        for _ in range(3):
            trainer.train_epoch()
        drift = trainer.anchor_drift_sq()
        assert drift == pytest.approx(_drift_sq(trainer.model.state_dict(), start, trainer.model), rel=1e-5)
        return drift

    free, anchored = drift_after_training(0.0), drift_after_training(10.0)
    assert free > 0 and anchored < 0.2 * free
    unset = Trainer(TrainConfig(sequence_steps=24, model=small, init_checkpoint="start.pt", anchor_weight=1.0), dataset)
    with pytest.raises(ValueError, match="set_anchor"):  # a pull with nothing to pull toward is not silently 0
        unset.train_epoch()

    pull_only = TrainConfig(sequence_steps=24, model=small, learning_rate=3e-3, init_checkpoint="start.pt",
                            anchor_weight=1.0, loss_weights=LossWeights(image=0.0, angle=0.0, torque=0.0,
                                                                        attention=0.0))
    trainer = Trainer(pull_only, dataset)
    moved = {name: value + 0.05 if value.is_floating_point() else value for name, value in start.items()}
    trainer.model.load_state_dict(moved)
    trainer.set_anchor(start)
    drifts = [trainer.anchor_drift_sq()]
    for _ in range(2):
        trainer.train_epoch()
        drifts.append(trainer.anchor_drift_sq())
    assert drifts[2] < drifts[1] < drifts[0]


def test_anchor_weight_runs_pull_toward_the_init_checkpoint_and_keep_that_pull_on_resume(trained, data_dir, tmp_path,
                                                                                        capsys):
    """`studio train --init CK --set anchor_weight=W` records W, logs each epoch's squared distance from
    CK's weights (and only CK's: a resumed run measures from CK, not from where it resumed); with CK
    gone a resume is refused in one line; without --init the option is refused in one line before
    any folder is made."""
    import shutil

    init = tmp_path / "start.pt"
    shutil.copy(trained / "best.pt", init)
    run_dir = tmp_path / "anchored"
    args = ["train", "--init", str(init), "--data", str(data_dir), "--out", str(run_dir), "--threads", "1",
            "--set", "anchor_weight=0.5"]
    assert studio_main([*args, "--epochs", "1"]) == 0
    config = TrainConfig.model_validate_json((run_dir / "config.json").read_text())
    assert config.anchor_weight == 0.5 and config.init_checkpoint == str(init)
    start = load_checkpoint(init)
    model = start.build_model()
    assert studio_main(["train", "--resume", "--epochs", "2", "--out", str(run_dir)]) == 0
    rows = read_log(run_dir)
    assert [r.epoch for r in rows] == [1, 2]
    last = load_checkpoint(run_dir / "last.pt").state_dict
    assert rows[-1].anchor_drift_sq > 0
    assert rows[-1].anchor_drift_sq == pytest.approx(_drift_sq(last, start.state_dict, model), rel=1e-4)
    assert read_log(trained)[-1].anchor_drift_sq is None  # a run without the pull logs none
    init.rename(tmp_path / "moved.pt")
    capsys.readouterr()
    assert studio_main(["train", "--resume", "--epochs", "3", "--out", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert "cannot resume" in err and "anchor_weight pulls toward its start checkpoint" in err and str(init) in err
    assert len(err.strip().splitlines()) == 1 and len(read_log(run_dir)) == 2  # nothing trained
    assert studio_main(["train", "--data", str(data_dir), "--out", str(tmp_path / "bad"),
                        "--set", "anchor_weight=0.5"]) == 2
    err = capsys.readouterr().err
    assert "anchor_weight > 0 pulls toward a start checkpoint" in err and "--init" in err
    assert len(err.strip().splitlines()) == 1
    for bad in ("-1", "nan"):
        assert studio_main([*args[:-2], "--out", str(tmp_path / "bad"), "--set", f"anchor_weight={bad}"]) == 2
        assert "anchor_weight" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_a_fine_tune_and_its_resume_keep_the_drive_their_start_checkpoint_names(trained, data_dir, tmp_path):
    """The shipped policy names its drive (--torque-feedforward right); a policy fine-tuned from it
    (`studio train --init`) was trained on rollouts driven that way and is driven so too."""
    from policy.checkpoint import save_checkpoint
    from policy.drive import DriveSettings

    start = load_checkpoint(trained / "best.pt")
    assert start.metadata.drive is None  # trained from scratch: names none
    led = tmp_path / "led.pt"
    save_checkpoint(led, start.build_model(),
                    start.metadata.model_copy(update={"drive": DriveSettings(torque_feedforward="right")}))
    run_dir = tmp_path / "tuned"
    assert studio_main(["train", "--init", str(led), "--data", str(data_dir), "--out", str(run_dir), "--threads", "1",
                        "--epochs", "1"]) == 0
    assert load_checkpoint(run_dir / "last.pt").metadata.drive == DriveSettings(torque_feedforward="right")
    assert studio_main(["train", "--resume", "--epochs", "2", "--out", str(run_dir)]) == 0
    for name in ("last.pt", "best.pt"):
        assert load_checkpoint(run_dir / name).metadata.drive.torque_feedforward == "right"


def test_drive_options_given_to_train_are_named_by_its_checkpoints_over_the_start_s(trained, data_dir, tmp_path,
                                                                                    capsys):
    """A fine-tune on rollouts driven with the torque lead names it (`studio train --set
    drive.torque_feedforward=right`), so `studio eval` drives it so untold; an option not given is still the start's."""
    from policy.checkpoint import save_checkpoint
    from policy.drive import DriveSettings

    start = load_checkpoint(trained / "best.pt")
    unfed = tmp_path / "unfed.pt"  # a start naming the velocity feed-forward off
    save_checkpoint(unfed, start.build_model(),
                    start.metadata.model_copy(update={"drive": DriveSettings(velocity_feedforward=False)}))
    base = ["train", "--data", str(data_dir), "--threads", "1", "--epochs", "1"]
    run_dir = tmp_path / "led"
    assert studio_main([*base, "--init", str(unfed), "--out", str(run_dir), "--set",
                        "drive.torque_feedforward=right"]) == 0
    both = DriveSettings(velocity_feedforward=False, torque_feedforward="right")
    assert load_checkpoint(run_dir / "last.pt").metadata.drive == both
    assert studio_main(["train", "--resume", "--epochs", "2", "--out", str(run_dir)]) == 0
    assert load_checkpoint(run_dir / "last.pt").metadata.drive == both
    # from scratch: the options given over the defaults
    fresh = tmp_path / "fresh"
    assert studio_main([*base, "--out", str(fresh), "--set", "drive.torque_feedforward=both"]) == 0
    assert load_checkpoint(fresh / "last.pt").metadata.drive == DriveSettings(torque_feedforward="both")
    capsys.readouterr()
    # refused in one line, nothing trained: a resume told another drive; ensembling a one-step head
    assert studio_main(["train", "--resume", "--epochs", "3", "--out", str(run_dir), "--set",
                        "drive.torque_feedforward=none"]) == 2
    err = capsys.readouterr().err
    assert "keeps the drive it names" in err and len(err.strip().splitlines()) == 1
    assert len(read_log(run_dir)) == 2
    # the options that name data or a model were dropped on a resume, silently; now refused too
    assert studio_main(["train", "--resume", "--epochs", "3", "--out", str(run_dir), "--model", "baseline",
                        "--data", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--model, --data would change them" in err and len(err.strip().splitlines()) == 1
    assert studio_main(["train", "--resume", "--epochs", "1", "--out", str(run_dir)]) == 2  # fewer than it has
    assert "has trained 2 epochs already" in capsys.readouterr().err
    assert len(read_log(run_dir)) == 2
    assert studio_main([*base, "--out", str(tmp_path / "bad"), "--set", "drive.temporal_ensemble=0.5"]) == 2
    err = capsys.readouterr().err
    assert "multi-step joint head" in err and len(err.strip().splitlines()) == 1
    assert studio_main([*base, "--out", str(tmp_path / "bad"), "--set", "drive.temporal_ensemble=nan"]) == 2
    assert "finite" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_the_along_body_direction_is_the_points_motion_per_cm_and_flat_placements_are_refused():
    from policy.train import fit_dx_direction

    g = torch.Generator().manual_seed(0)
    placement_cm = 6.0 * torch.rand(40, 3, generator=g) - 3.0
    motion = torch.randn(3, 10, generator=g)  # how 10 point coordinates move per cm (dx, dy) and per degree
    points = 0.5 + 0.01 * placement_cm @ motion
    torch.testing.assert_close(fit_dx_direction(points, placement_cm), 0.01 * motion[0], atol=1e-5, rtol=1e-4)
    with pytest.raises(MismatchedEpisodes, match="different places along the body"):
        fit_dx_direction(points, torch.zeros(40, 3))
    with pytest.raises(MismatchedEpisodes, match="different places along the body"):
        fit_dx_direction(points[:3], placement_cm[:3])


def test_right_dx_noise_shifts_each_sequences_right_points_along_that_direction_and_reaches_the_model():
    from studio.bench.policy import synthetic_episodes
    from policy.data import Augmentation

    dataset = SequenceDataset(synthetic_episodes(8, 12, seed=5), sequence_steps=12)
    dataset.placement_cm = 6.0 * torch.rand(8, 3, generator=torch.Generator().manual_seed(1)) - 3.0
    sigma_cm = 2.0
    config = TrainConfig(batch_size=4, sequence_steps=12, model=ModelConfig(conv_channels=(4, 8)),
                         augmentation=Augmentation.none().model_copy(update={"right_dx_noise_cm": sigma_cm}))
    trainer = Trainer(config, dataset)
    u = trainer.right_dx_direction
    assert u is not None and u.shape == (10,) and float(u.abs().max()) > 0
    images = dataset.batch(list(range(8))).image_right0
    with torch.no_grad():
        clean = trainer.model.attention_points(images, right=True).reshape(8, -1)
        shifts = [trainer._shifted_right_points(images).reshape(8, -1) - clean for _ in range(50)]
    scale_cm = torch.stack([(s @ u) / (u @ u) for s in shifts])  # [50, 8] cm each sequence was moved
    for s, cm in zip(shifts, scale_cm):
        torch.testing.assert_close(s, cm[:, None] * u, atol=1e-5, rtol=1e-3)  # only along u
    assert float(scale_cm.std()) == pytest.approx(sigma_cm, rel=0.15)
    seen = []
    forward = trainer.model.forward

    def spy(*args, **kwargs):
        seen.append((args[1], kwargs.get("points_right")))
        return forward(*args, **kwargs)

    trainer.model.forward = spy
    trainer.train_epoch()
    assert seen and all(image is None and points is not None for image, points in seen)
    # without the option the model computes the clean points itself, as before
    plain = Trainer(config.model_copy(update={"augmentation": Augmentation.none()}), dataset)
    assert plain.right_dx_direction is None and plain._shifted_right_points(images) is None
