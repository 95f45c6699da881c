"""research.sknet_attention: the frozen probe (a fixed whatever the input), the logit probe, the numbers."""

import numpy as np
import pytest
import torch

from policy.model.sknet import SelectiveKernel
from research.sknet_attention import LogitProbe, freeze_attention, phase_slices, summarise


def _sknet(seed: int = 0) -> SelectiveKernel:
    torch.manual_seed(seed)
    return SelectiveKernel(joints=14, channels_per_modality=2, hidden_dim=8, negative_slope=0.01)


def test_frozen_weights_are_the_same_at_any_input_and_mix_the_branches_with_them():
    sk = _sknet()
    torch.manual_seed(1)
    x1, x2 = torch.randn(3, 28), 5.0 * torch.randn(2, 28)
    free1, free2 = sk(x1), sk(x2)
    assert not torch.allclose(free1.a[0], free2.a[0])  # unfrozen, a depends on the input
    frozen_a = torch.tensor([0.2, 0.7, 0.9, 0.4])
    handle = freeze_attention(sk, frozen_a)
    out1, out2 = sk(x1), sk(x2)
    for out in (out1, out2):
        torch.testing.assert_close(out.a, frozen_a.expand_as(out.a), atol=1e-6, rtol=0)
        torch.testing.assert_close(out.a + out.b, torch.ones_like(out.a))
    # the branches still see the input: features = a·U3 + (1 − a)·U5 with the frozen a
    x = x1.reshape(3, 2, 14, 1)
    u3, u5 = sk.act(sk.branch3(x)), sk.act(sk.branch5(x))
    expected = frozen_a[None, :, None, None] * u3 + (1 - frozen_a)[None, :, None, None] * u5
    torch.testing.assert_close(out1.features, expected.reshape(3, -1), atol=1e-6, rtol=1e-5)
    handle.remove()
    torch.testing.assert_close(sk(x1).a, free1.a)  # removed: the model's own a again


def test_freezing_refuses_the_wrong_count_and_weights_outside_0_1():
    sk = _sknet()
    with pytest.raises(ValueError, match="channels"):
        freeze_attention(sk, [0.5, 0.5])
    with pytest.raises(ValueError, match="between 0 and 1"):
        freeze_attention(sk, [0.0, 0.5, 0.5, 1.0])


def test_the_logit_probe_reads_the_difference_whose_sigmoid_is_a():
    sk = _sknet(3)
    probe = LogitProbe(sk)
    out = sk(torch.randn(4, 28))
    torch.testing.assert_close(torch.sigmoid(probe.last), out.a, atol=1e-6, rtol=0)
    probe.remove()


def test_phases_and_the_lift_onset_change():
    steps, onset = 60, 40
    a = np.full((steps, 4), 0.5)
    a[onset:, 0] = 0.8  # angle channel 0 jumps at the onset
    a[:, 3] = 0.95  # torque channel 1 saturated throughout
    assert phase_slices(steps, 20, onset) == {"reach": slice(0, 20), "insert": slice(20, 40), "lift": slice(40, 60)}
    assert set(phase_slices(steps, None, None)) == {"reach"}
    out = summarise(a, np.zeros((steps, 4)), 20, onset)
    assert out["lift_onset_change"]["angle0"] == pytest.approx(0.3)
    assert out["lift_onset_change"]["angle"] == pytest.approx(0.15)
    assert out["lift_onset_change"]["torque"] == pytest.approx(0.0)
    assert out["saturation"]["torque"]["above_0.9"] == pytest.approx(0.5)
    assert out["saturation"]["angle"]["above_0.9"] == 0.0
    assert out["phases"]["lift"]["angle0"]["mean"] == pytest.approx(0.8)
    assert out["phases"]["reach"]["angle0"]["max"] == pytest.approx(0.5)


def test_a_closed_loop_trial_records_a_per_channel_and_freezing_holds_it():
    """A few steps of the shipped policy through the evaluation's drive: a per channel and the
    logit difference each step (a = sigmoid of it); frozen, every step's a is the frozen one."""
    from pathlib import Path

    from research.sknet_attention import run_trial
    from studio.evaluation.runner import PolicySpec
    from studio.sim import World, WorldConfig

    shipped = Path(__file__).resolve().parents[2] / "policy" / "pretrained" / "sknet_dagger.pt"
    spec = PolicySpec(kind="checkpoint", checkpoint=str(shipped))
    world = World(WorldConfig())
    try:
        free = run_trial(spec, world, 62.0, 0, 0, steps=6)
        frozen_a = np.array([0.3, 0.6, 0.8, 0.1])
        frozen = run_trial(spec, world, 62.0, 0, 0, frozen_a=frozen_a, steps=6)
    finally:
        world.close()
    assert free.a.shape == free.logit.shape == (6, 4) and not free.frozen
    np.testing.assert_allclose(1 / (1 + np.exp(-free.logit)), free.a, atol=1e-5)
    assert not np.allclose(free.a, frozen_a, atol=0.05)
    np.testing.assert_allclose(frozen.a, np.broadcast_to(frozen_a, (6, 4)), atol=1e-6)


def test_the_reachable_range_spans_what_the_selection_gives_over_the_box():
    from research.sknet_attention import reachable_range

    sk = _sknet(5)
    out = reachable_range(sk, samples=500)
    assert set(out) == {"angle0", "angle1", "torque0", "torque1"}
    a = sk(torch.rand(200, 28)).a
    for i, name in enumerate(out):
        r = out[name]
        assert 0.0 < r["min"] <= r["p1"] <= r["p99"] <= r["max"] < 1.0
        assert r["min"] < float(a[:, i].mean()) < r["max"]
