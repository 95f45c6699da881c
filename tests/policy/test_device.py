"""``--device auto|cpu|cuda``: which device each name resolves to, the one-line refusal of a GPU
that is not there (this CI machine has none; a machine with one is mocked away and back), the
GPU's bf16 autocast choice, and that a training step keeps every tensor on the trainer's device
(checked on PyTorch's ``meta`` device, which refuses a CPU tensor beside its own as CUDA does)."""

from __future__ import annotations

import pytest
import torch

from policy.config import TrainConfig
from policy.data import SequenceDataset
from policy.device import DeviceUnavailable, autocast, autocast_dtype, resolve_device
from policy.train import Trainer, train
from studio.bench.policy import synthetic_episodes
from studio.commands.main import main

from policy_support import two_demonstrations


@pytest.fixture
def no_gpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)


@pytest.fixture
def two_gpus(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)


def test_cpu_is_the_cpu_and_auto_is_the_cpu_without_a_gpu(no_gpu):
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cpu")
    assert resolve_device("auto", local_rank=1) == torch.device("cpu")


def test_auto_and_cuda_take_the_processes_own_gpu_where_there_are_gpus(two_gpus):
    assert resolve_device("auto") == torch.device("cuda", 0)
    assert resolve_device("auto", local_rank=1) == torch.device("cuda", 1)
    assert resolve_device("cuda", local_rank=1) == torch.device("cuda", 1)
    assert resolve_device("cuda:1") == torch.device("cuda", 1)
    assert resolve_device("cpu") == torch.device("cpu")


def test_a_gpu_past_the_last_is_refused_naming_how_many_there_are(two_gpus):
    with pytest.raises(DeviceUnavailable, match=r"has 2 GPU\(s\) \(cuda:0..cuda:1\)"):
        resolve_device("cuda:2")


def test_cuda_without_a_gpu_is_refused_naming_why_and_the_way_out(no_gpu, monkeypatch):
    monkeypatch.setattr(torch.version, "cuda", None)
    with pytest.raises(DeviceUnavailable, match=r"^--device cuda: this torch \(.*\) is a CPU-only build; "
                                                r"install a CUDA build of torch, or train with --device cpu$"):
        resolve_device("cuda")
    monkeypatch.setattr(torch.version, "cuda", "12.8")
    with pytest.raises(DeviceUnavailable, match=r"\(CUDA 12.8\) sees no GPU; check the driver and "
                                                r"CUDA_VISIBLE_DEVICES, or train with --device cpu$"):
        resolve_device("cuda")


@pytest.mark.parametrize("name", ["gpu", "cuda:x", "cpu:0", "", "mps"])
def test_an_unknown_device_name_is_refused(name):
    with pytest.raises(ValueError, match="choose auto, cpu or cuda"):
        resolve_device(name)


def test_bf16_autocast_on_a_gpu_with_bf16_only(monkeypatch):
    gpu = torch.device("cuda", 0)
    assert autocast_dtype(torch.device("cpu")) is None  # the CPU's bf16 is the model's own switch
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: True)
    assert autocast_dtype(gpu) == torch.bfloat16
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: False)
    assert autocast_dtype(gpu) is None
    with autocast(torch.device("cpu")):
        assert not torch.is_autocast_enabled("cpu")


def test_studio_train_refuses_a_missing_gpu_in_one_line_before_writing_anything(tmp_path, no_gpu, capsys):
    out = tmp_path / "run"
    assert main(["train", "--device", "cuda", "--data", str(tmp_path / "data"), "--out", str(out), "--epochs", "1"]) == 2
    stdout, err = capsys.readouterr()
    assert stdout == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("studio train: error: --device cuda: ") and "--device cpu" in lines[0]
    assert not out.exists()
    assert main(["train", "--device", "tpu", "--data", str(tmp_path / "data"), "--out", str(out)]) == 2
    assert "unknown device 'tpu'" in capsys.readouterr().err
    assert not out.exists()


def test_studio_bench_policy_refuses_a_missing_gpu_and_device_elsewhere(no_gpu, capsys):
    assert main(["bench", "policy", "--device", "cuda", "--json"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.strip().startswith("studio bench: error: --device cuda: ")
    assert main(["bench", "sim", "--device", "cpu", "--json"]) == 2
    assert "--device is for `studio bench policy`" in capsys.readouterr().err


def test_every_tensor_of_a_training_step_lives_on_the_trainers_device():
    """A CPU tensor made inside the forward pass or the loss (a grid, a channel weight, the anchor,
    a noise draw) would fail on a GPU; ``meta`` refuses it the same way, so this catches it here."""
    episodes = synthetic_episodes(5, 8, seed=1)
    for i, episode in enumerate(episodes):
        episode.metadata.placement_dx_m = 0.01 * i  # the right-view shift's direction needs a spread
    dataset = SequenceDataset(episodes, sequence_steps=8)
    config = TrainConfig.model_validate({
        "sequence_steps": 8, "batch_size": 2, "model": {"right_point_norm": True},
        "augmentation": {"right_dx_noise_cm": 1.0},
        "loss_weights": {"angle_channels": [1.0 + 0.1 * i for i in range(14)], "placement": 0.1, "palm": 0.1}})
    trainer = Trainer(config, dataset, None, device="meta")
    trainer.set_anchor({name: p.detach() for name, p in trainer.model.named_parameters()})
    assert {p.device.type for p in trainer.model.parameters()} == {"meta"}
    batch = trainer.train_set.batch([0, 1], trainer.augmenter, trainer.input_dtype).to(trainer.device)
    assert batch.joints.device.type == "meta"
    points_right = trainer._shifted_right_points(batch.image_right0)
    assert points_right is not None
    output = trainer.network(batch.images_left, None, batch.joints, prior_joints=batch.prior_joints,
                             joint_input_mix=config.joint_input_mix, points_right=points_right)
    loss = trainer._loss(output, batch, None).total + 1e-3 * trainer._anchor_drift()
    assert loss.device.type == "meta"
    loss.backward()
    assert all(p.grad is not None and p.grad.device.type == "meta"
               for p in trainer.model.parameters() if p.requires_grad)


def test_a_cpu_run_trains_with_device_cpu_and_its_checkpoint_holds_cpu_tensors(tmp_path):
    from policy.checkpoint import load_checkpoint

    data = two_demonstrations(tmp_path / "data", seed=3)
    config = TrainConfig.model_validate({"data_dir": str(data), "epochs": 1, "sequence_steps": 40, "threads": 1})
    result = train(config, tmp_path / "run", device=resolve_device("cpu"))
    checkpoint = load_checkpoint(result.last_checkpoint)
    assert {t.device.type for t in checkpoint.state_dict.values()} == {"cpu"}
