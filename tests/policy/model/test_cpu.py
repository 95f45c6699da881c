"""On a CPU without bfloat16 convolutions (AMD EPYC with AVX2 only) the default training and
inference configurations still run: the code asks :mod:`policy.model.cpu` and stays in float32.

The CPU's answer is simulated on every host: ``bf16_supported`` reports False, and the fused
oneDNN call raises for bfloat16 inputs as it does on such a CPU, so a path that would not run
there fails here too.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policy.model import cpu, layers
from policy_support import one_torch_thread, two_demonstrations  # noqa: F401  (autouse fixture)


@pytest.fixture()
def no_bf16_cpu(monkeypatch):
    monkeypatch.setattr(cpu, "bf16_supported", lambda: False)
    fused = layers._fused_conv3x3
    calls = {"fused": 0}

    def like_an_avx2_host(images, weight, bias, transposed, negative_slope):
        if images.dtype == torch.bfloat16:
            raise RuntimeError("mkldnn_convolution: bf16 path needs the cpu support avx_ne_convert or "
                               "avx512bw, avx512vl and avx512dq")
        calls["fused"] += 1
        return fused(images, weight, bias, transposed, negative_slope)

    monkeypatch.setattr(layers, "_fused_conv3x3", like_an_avx2_host)
    return calls


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return two_demonstrations(tmp_path_factory.mktemp("no-bf16-data"), seed=5)


def test_the_default_training_configuration_trains_in_float32_without_bf16(no_bf16_cpu, data_dir, tmp_path,
                                                                             monkeypatch):
    from policy.config import TrainConfig
    from policy.train import train

    dtypes = set()
    conv3x3 = layers.conv3x3

    def recording_conv3x3(images, conv, negative_slope, fused=True):
        bf16 = torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16
        dtypes.add(torch.bfloat16 if bf16 else images.dtype)
        return conv3x3(images, conv, negative_slope, fused)

    monkeypatch.setattr(layers, "conv3x3", recording_conv3x3)
    config = TrainConfig(data_dir=str(data_dir), epochs=1, seed=0, threads=1)
    assert config.bf16_convolutions  # the default asks for bf16 where the CPU has it
    result = train(config, tmp_path / "run")
    assert np.isfinite(result.best_validation_loss)
    assert (tmp_path / "run" / "best.pt").is_file()
    assert dtypes == {torch.float32}  # every convolution of the run saw float32
    if cpu.fused_convolutions_available():
        assert no_bf16_cpu["fused"] > 0  # the float32 fused path is still taken where the build has it


def test_the_shipped_policy_drives_in_float32_without_bf16(no_bf16_cpu):
    from policy.infer import PolicyRunner
    from policy.pretrained import PRETRAINED_SKNET
    from studio.sim import World, WorldConfig

    runner = PolicyRunner.load(PRETRAINED_SKNET)
    assert runner.metadata.train_config.bf16_convolutions  # it was trained with them
    assert runner.model.bf16_convolutions is False  # and drives without them here
    world = World(WorldConfig(render=True))
    try:
        observation = world.reset(bed_height_cm=65.0)
        runner.reset(observation)
        for _ in range(3):
            step = runner.step(observation)
            assert np.isfinite(step.joint_targets_rad).all()
    finally:
        world.close()
