"""The SARNN + SKNet model: shapes, attention maths, gradient flow, and that it can learn."""

from __future__ import annotations

import pytest
import torch

from policy.model import SARNN, LossWeights, ModelConfig, cpu, prediction_loss
from policy.model.sarnn import SarnnOutput
from policy.model.layers import (ConvStack, ImageDecoder, InverseSpatialSoftmax, SpatialSoftmax, conv3x3,
                                 conv_output_size)
from policy.model.sknet import SelectiveKernel
from policy_support import one_torch_thread  # noqa: F401  (autouse fixture)

# Small images keep these tests fast; the architecture is the same at 64×64.
SIZE = 24
B, T = 2, 6


def _model(kind: str = "sknet", **overrides) -> SARNN:
    torch.manual_seed(0)
    return SARNN(ModelConfig(kind=kind, image_size_px=SIZE, **overrides))


def _inputs(b: int = B, t: int = T, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(b, t, 3, SIZE, SIZE, generator=g)
    right0 = torch.rand(b, 3, SIZE, SIZE, generator=g)
    joints = torch.rand(b, t, 28, generator=g)
    return images, right0, joints


@pytest.mark.parametrize("kind", ["sknet", "baseline"])
def test_forward_shapes(kind):
    model = _model(kind)
    images, right0, joints = _inputs()
    out = model(images, right0, joints)
    k = model.config.attention_points
    assert out.joints.shape == (B, T, 28)
    assert out.points_left.shape == out.points_predicted.shape == (B, T, k, 2)
    assert out.points_right.shape == (B, k, 2)
    assert out.images.shape == (B, T, 3, SIZE, SIZE)
    assert out.state[0].shape == out.state[1].shape == (1, B, model.config.hidden_size)
    if kind == "sknet":
        channels = 2 * model.config.sk_channels_per_modality
        assert out.sk_a.shape == out.sk_b.shape == (B, T, channels)
    else:
        assert out.sk_a is None and out.sk_b is None


def test_baseline_feeds_raw_joints_to_the_lstm_and_has_no_sknet():
    baseline, sknet = _model("baseline"), _model("sknet")
    k = baseline.config.attention_points
    assert baseline.sknet is None
    assert baseline.lstm.input_size == 4 * k + 28
    assert sknet.lstm.input_size == 4 * k + sknet.sknet.out_features
    # everything but SKNet (and the LSTM input width) is shared architecture
    skip = ("sknet.", "lstm.weight_ih")
    shapes = {n: p.shape for n, p in sknet.named_parameters() if not n.startswith(skip)}
    assert shapes == {n: p.shape for n, p in baseline.named_parameters() if not n.startswith(skip)}


def test_sknet_branch_weights_sum_to_one_per_channel():
    sk = SelectiveKernel(joints=14, channels_per_modality=3, hidden_dim=8, negative_slope=0.01)
    out = sk(torch.randn(50, 28) * 3)
    assert torch.allclose(out.a + out.b, torch.ones_like(out.a), atol=1e-6)
    assert (out.a > 0).all() and (out.a < 1).all()
    per = sk.per_modality(out.a)
    assert set(per) == {"angle", "torque"} and per["angle"].shape == (50,)
    assert out.features.shape == (50, sk.out_features) == (50, 2 * 3 * 14)


def test_sknet_modalities_do_not_mix():
    """Angle channels see only angles, torque channels only torques: a, b per modality mean what they say."""
    torch.manual_seed(0)
    sk = SelectiveKernel(joints=14, channels_per_modality=2, hidden_dim=4, negative_slope=0.01)
    x = torch.randn(1, 28, requires_grad=True)
    u3 = sk.branch3(x.reshape(1, 2, 14, 1))
    u3[:, :2].sum().backward()  # angle channels
    assert x.grad[0, :14].abs().sum() > 0 and x.grad[0, 14:].abs().sum() == 0


def test_spatial_softmax_of_one_hot_image_returns_its_location():
    h, w = 11, 17
    ssm = SpatialSoftmax(h, w, temperature=1e-3)
    feature = torch.zeros(1, 2, h, w)
    feature[0, 0, 3, 12] = 1.0  # row 3, column 12
    feature[0, 1, 10, 0] = 1.0
    points = ssm(feature)
    assert points[0, 0].tolist() == pytest.approx([12 / (w - 1), 3 / (h - 1)], abs=1e-4)
    assert points[0, 1].tolist() == pytest.approx([0.0, 1.0], abs=1e-4)


def test_inverse_spatial_softmax_peaks_at_the_point():
    h = w = 21
    issm = InverseSpatialSoftmax(h, w, heatmap_size=0.05)
    points = torch.tensor([[[0.25, 0.75], [1.0, 0.0]]])  # (x, y)
    heat = issm(points)
    assert heat.shape == (1, 2, h, w)
    for c, (row, col) in enumerate([(15, 5), (0, 20)]):
        flat = int(heat[0, c].argmax())
        assert divmod(flat, w) == (row, col)
        assert float(heat[0, c, row, col]) == pytest.approx(1.0)
    # it falls off with distance
    assert heat[0, 0, 15, 10] < heat[0, 0, 15, 6] < heat[0, 0, 15, 5]


def test_spatial_softmax_then_inverse_round_trips_a_point():
    side = conv_output_size(SIZE)
    ssm, issm = SpatialSoftmax(side, side, 1e-4), InverseSpatialSoftmax(side, side, 0.01)
    points = torch.tensor([[[0.3, 0.6]]])
    assert ssm(issm(points)).tolist()[0][0] == pytest.approx([0.3, 0.6], abs=0.03)


@pytest.mark.parametrize("kind", ["sknet", "baseline"])
def test_gradients_reach_every_module(kind):
    model = _model(kind)
    images, right0, joints = _inputs()
    out = model(images, right0, joints)
    next_images, next_joints = torch.rand_like(out.images), torch.rand_like(out.joints)
    prediction_loss(out, next_images, next_joints).total.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert missing == []


def test_attention_error_compares_predicted_with_next_encoder_points():
    model = _model()
    out = model(*_inputs())
    terms = prediction_loss(out, torch.zeros_like(out.images), torch.zeros_like(out.joints),
                            LossWeights(image=0.0, angle=0.0, torque=0.0, attention=1.0))
    expected = ((out.points_predicted[:, :-1] - out.points_left[:, 1:]) ** 2).mean()
    assert torch.allclose(terms.attention, expected)
    assert torch.allclose(terms.total, expected)


def test_chunked_convolutions_give_the_same_result():
    """The conv stacks run in chunks of images for speed; chunking must not change anything."""
    model = _model()
    inputs = _inputs()
    model.conv_chunk_images = 1000
    whole = model(*inputs)
    model.conv_chunk_images = 5  # 12 images -> chunks of 5, 5, 2
    chunked = model(*inputs)
    for a, b in ((whole.joints, chunked.joints), (whole.images, chunked.images),
                 (whole.points_left, chunked.points_left)):
        assert torch.allclose(a, b, atol=1e-5)


def _conv_pass(conv, images, slope, fused, bf16):
    """Output and (input, weight, bias) gradients of one conv3x3 call on a fixed loss."""
    images = images.clone().requires_grad_()
    conv.zero_grad(set_to_none=True)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        out = conv3x3(images, conv, slope, fused=fused)
    assert (type(out.grad_fn).__name__ == "_Conv3x3FunctionBackward") == fused  # the path under test ran
    (out.float() * torch.linspace(-1, 1, out.numel()).reshape(out.shape)).sum().backward()
    return out.detach().float(), images.grad.float(), conv.weight.grad.clone(), conv.bias.grad.clone()


needs_fused = pytest.mark.skipif(not cpu.fused_convolutions_available(),
                                 reason="this torch build has no oneDNN fused convolutions")
needs_bf16 = pytest.mark.skipif(not cpu.bf16_supported(), reason=cpu.bf16_missing_reason())


@needs_fused
@pytest.mark.parametrize("layout, bf16, tol", [
    pytest.param(torch.channels_last, False, 1e-5, id="fp32-channels_last"),
    pytest.param(torch.contiguous_format, False, 1e-5, id="fp32-contiguous"),
    pytest.param(torch.channels_last, True, 3e-2, id="bf16-channels_last", marks=needs_bf16),
])
@pytest.mark.parametrize("transposed", [False, True])
@pytest.mark.parametrize("slope", [0.01, None])
def test_fused_convolutions_give_pytorchs_outputs_and_gradients(transposed, slope, layout, bf16, tol):
    """The one-call conv + leaky ReLU (and its hand-written backward) must match PyTorch's
    modules: exactly up to float32 rounding, and to bfloat16 rounding under autocast (on a CPU
    with bf16 convolutions; the float32 cases run everywhere)."""
    torch.manual_seed(0)
    conv = torch.nn.ConvTranspose2d(5, 16, 3) if transposed else torch.nn.Conv2d(5, 16, 3)
    images = torch.randn(4, 5, 12, 12)
    fused = _conv_pass(conv, images.contiguous(memory_format=layout), slope, True, bf16)
    plain = _conv_pass(conv, images.contiguous(memory_format=layout), slope, False, bf16)
    for f, p in zip(fused, plain):
        assert f.shape == p.shape
        assert (f - p).abs().max() <= tol * p.abs().max(), (bf16, (f - p).abs().max(), p.abs().max())
    assert (fused[0] < 0).any() and (fused[0] > 0).any()  # the activation's both sides were exercised


@needs_fused
@pytest.mark.parametrize("bf16", [False, pytest.param(True, marks=needs_bf16)])
def test_the_model_trains_to_the_same_gradients_with_fused_and_plain_convolutions(bf16):
    """Switching the conv stacks and decoder to PyTorch's modules changes nothing but speed
    (float32: every gradient up to rounding; bfloat16, which the two paths round at different
    points: the whole gradient within 1 % — not each one, since the spatial softmax cancels a
    channel's bias gradient to a residual that rounding decides)."""
    model = _model()
    model.bf16_convolutions = bf16
    inputs = _inputs()
    images, _, joints = _inputs(seed=2)  # targets
    grads = {}
    for fused in (True, False):
        for module in model.modules():
            if isinstance(module, (ConvStack, ImageDecoder)):
                module.fused = fused
        model.zero_grad(set_to_none=True)
        out = model(*inputs)
        loss = prediction_loss(out, images, joints)
        loss.total.backward()
        grads[fused] = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
    assert grads[True].keys() == grads[False].keys()
    if bf16:
        fused_all = torch.cat([g.reshape(-1) for g in grads[True].values()])
        plain_all = torch.cat([grads[False][name].reshape(-1) for name in grads[True]])
        assert (fused_all - plain_all).norm() <= 0.01 * plain_all.norm()
    else:
        for name, g in grads[True].items():
            assert torch.allclose(g, grads[False][name], rtol=1e-4, atol=1e-6), name


@needs_fused
def test_a_bfloat16_training_pass_on_a_cpu_without_bf16_runs_pytorchs_modules(monkeypatch):
    """Under bf16 autocast on a CPU that reports no bf16 convolutions, conv3x3 never calls the
    fused oneDNN op (which raises there): it runs PyTorch's modules and still gives gradients."""
    monkeypatch.setattr(cpu, "bf16_supported", lambda: False)
    conv = torch.nn.Conv2d(5, 16, 3)
    images = torch.randn(2, 5, 12, 12, requires_grad=True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = conv3x3(images, conv, 0.01, fused=True)
    assert type(out.grad_fn).__name__ != "_Conv3x3FunctionBackward"
    out.float().sum().backward()
    assert images.grad is not None and torch.isfinite(images.grad).all()


def test_bfloat16_convolutions_move_points_far_less_than_the_training_noise_does():
    """bf16 autocast is used only where accuracy holds: the conv stacks and decoder move the
    attention points by about one grey level's worth, a fraction of what the pixel noise the
    model is trained with (σ = 0.02) does in float32."""
    import torch.nn.functional as F

    from policy.data import Augmentation

    model = _model()
    g = torch.Generator().manual_seed(1)
    smooth = F.interpolate(torch.rand(B, 3, 4, 4, generator=g), size=(SIZE, SIZE), mode="bilinear",
                           align_corners=False)  # images have structure, not per-pixel noise
    images = smooth[:, None].expand(B, T, 3, SIZE, SIZE).contiguous()
    sigma = Augmentation().pixel_noise_std
    noisy = (images + sigma * torch.randn(images.shape, generator=g)).clamp(0, 1)
    _, right0, joints = _inputs()
    with torch.no_grad():
        exact = model(images, right0, joints)
        augmented = model(noisy, right0, joints)
        model.bf16_convolutions = True
        fast = model(images, right0, joints)
    assert fast.joints.dtype == torch.float32 and fast.images.dtype == torch.float32
    bf16_shift = (fast.points_left - exact.points_left).abs().mean()
    noise_shift = (augmented.points_left - exact.points_left).abs().mean()
    assert bf16_shift < 0.5 * noise_shift
    assert (fast.joints - exact.joints).abs().max() < 1e-2
    assert (fast.images - exact.images).abs().max() < 2e-2


def test_without_image_decoding_the_feature_stack_and_decoder_do_not_run():
    model = _model()
    calls = []
    for module in (model.left_features, model.image_decoder):
        module.register_forward_hook(lambda *a: calls.append(1))
    out = model(*_inputs(), decode_images=False)
    assert out.images is None and calls == []
    model(*_inputs())
    assert len(calls) == 2


def test_a_step_at_a_time_equals_the_whole_sequence():
    """Closed loop runs one step at a time with the carried state; training runs whole sequences."""
    model = _model()
    images, right0, joints = _inputs(b=1)
    with torch.no_grad():
        whole = model(images, right0, joints, decode_images=False)
        state, points_right, steps = None, None, []
        for t in range(T):
            out = model(images[:, t:t + 1], right0 if points_right is None else None, joints[:, t:t + 1],
                        state=state, decode_images=False, points_right=points_right,
                        previous_joints=joints[:, t - 1] if t else None)
            state, points_right = out.state, out.points_right
            steps.append(out.joints)
    assert torch.allclose(torch.cat(steps, dim=1), whole.joints, atol=1e-5)


def test_standardised_right_points_use_the_fitted_spread_in_training_and_closed_loop_alike():
    """--right-point-norm: the LSTM reads each right-point coordinate minus its mean over the
    fitted (clean) right images, divided by their spread (floored); passes do not move the
    statistics, and a step at a time reads the same input as the whole sequence."""
    from policy.model.sarnn import RIGHT_POINT_MIN_STD

    model = _model(right_point_norm=True)
    images, right0, joints = _inputs(b=4)
    with torch.no_grad():
        model.fit_right_point_norm(right0)
        points = model.attention_points(right0, right=True).reshape(4, -1)
        spread = points.std(dim=0, unbiased=False)
        assert torch.allclose(model.right_point_mean, points.mean(dim=0), atol=1e-6)
        assert torch.allclose(model.right_point_std, spread.clamp(min=RIGHT_POINT_MIN_STD), atol=1e-7)
        standardised = model.right_point_input(points.reshape(4, -1, 2))
        wide = spread > RIGHT_POINT_MIN_STD
        assert wide.any()
        assert torch.allclose(standardised.mean(dim=0), torch.zeros(points.shape[1]), atol=1e-5)
        assert torch.allclose(standardised.std(dim=0, unbiased=False)[wide], torch.ones(int(wide.sum())), atol=1e-4)
        before = model.right_point_mean.clone()
        model.train()
        whole = model(images[:1], right0[:1], joints[:1], decode_images=False)
        state, steps = None, []
        for t in range(T):
            out = model.step(images[0, t], joints[0, t], points[0].reshape(-1, 2), state,
                             previous_joints=joints[0, t - 1] if t else None)
            state = out.state
            steps.append(out.joints)
    assert torch.equal(model.right_point_mean, before)  # only fitting moves them
    assert torch.allclose(torch.stack(steps), whole.joints[0], atol=1e-5)  # closed loop reads the same input
    raw = _model()
    assert not hasattr(raw, "right_point_mean")  # off by default: older checkpoints load unchanged


@pytest.mark.parametrize("kind", ["sknet", "baseline"])
def test_tiny_overfit_loss_falls_tenfold(kind):
    torch.manual_seed(0)
    model = SARNN(ModelConfig(kind=kind, image_size_px=16, conv_channels=(4, 8), hidden_size=32))
    g = torch.Generator().manual_seed(3)
    t = 10
    # two short sequences with smooth, learnable structure
    phase = torch.linspace(0, 3.0, t + 1)
    joints = torch.stack([0.5 + 0.4 * torch.sin(phase[:, None] * (1 + torch.arange(28) / 10) + s) for s in (0.0, 1.0)])
    images = torch.rand(2, 1, 3, 16, 16, generator=g).expand(2, t + 1, 3, 16, 16) * 0.5 + 0.25
    right0 = images[:, 0]
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)

    def loss_now():
        out = model(images[:, :-1], right0, joints[:, :-1])
        return prediction_loss(out, images[:, 1:], joints[:, 1:]).total

    first = loss_now().item()
    for _ in range(250):
        opt.zero_grad()
        loss = loss_now()
        loss.backward()
        opt.step()
    assert loss_now().item() < first / 10


def test_the_joint_head_adds_to_its_prior_and_starts_from_it():
    images, right0, joints = _inputs()
    previous = torch.rand(B, 28, generator=torch.Generator().manual_seed(9))
    with torch.no_grad():
        change = _model(joint_prediction="change")
        assert torch.equal(change(images, right0, joints, decode_images=False).joints, joints)
        change.joint_head.bias.fill_(0.1)
        torch.testing.assert_close(change(images, right0, joints, decode_images=False).joints, joints + 0.1)
        # velocity: angles move on at their last step's velocity, torques are held
        velocity = _model(joint_prediction="velocity")
        out = velocity(images, right0, joints, decode_images=False, previous_joints=previous).joints
        before = torch.cat([previous[:, None], joints[:, :-1]], dim=1)
        torch.testing.assert_close(out[..., :14], 2 * joints[..., :14] - before[..., :14])
        torch.testing.assert_close(out[..., 14:], joints[..., 14:])
        still = velocity(images, right0, joints, decode_images=False).joints  # J(-1) = J(0): at rest
        torch.testing.assert_close(still[:, 0], joints[:, 0])
        absolute = _model(joint_prediction="absolute")(images, right0, joints, decode_images=False).joints
    assert not torch.allclose(absolute, joints, atol=1e-2)


def test_the_change_head_steps_in_units_of_the_step_scale_and_is_judged_in_them():
    images, right0, joints = _inputs()
    model = _model(joint_prediction="change")
    scale = torch.linspace(0.001, 0.01, 28)
    with torch.no_grad():
        model.joint_step_scale.copy_(scale)
        model.joint_head.bias.fill_(1.0)  # "one typical step up" in every channel
        out = model(images, right0, joints, decode_images=False)
        torch.testing.assert_close(out.joints, joints + scale)
        # an error of one step counts 1 in every channel, however small the channel's steps
        terms = prediction_loss(out, images, joints, LossWeights(image=0.0, angle=1.0, torque=1.0, attention=0.0))
        assert terms.angle.item() == pytest.approx(1.0, rel=1e-4)
        assert terms.torque.item() == pytest.approx(1.0, rel=1e-4)
        # the prior the step is added to can differ from the input (noisy input, clean prior)
        prior = joints + 0.05
        moved = model(images, right0, joints, decode_images=False, prior_joints=prior)
        torch.testing.assert_close(moved.joints, prior + scale)
    assert "joint_step_scale" in model.state_dict()  # travels with the checkpoint


def test_angle_channel_weights_weigh_each_angle_error_and_keep_their_mean_at_one():
    """LossWeights.angle_channels: the angle term is the channel-weighted MSE (weights rescaled
    to mean 1), for J(t+1) and the later horizons alike; torques and ``joint`` are untouched."""
    model = _model(joint_horizon=2)
    images, right0, joints = _inputs()
    with torch.no_grad():
        out = model(images, right0, joints, decode_images=False)
    target = out.joints.clone()
    target[..., 0] += 0.1  # an error in the first angle channel only
    exact_ahead = out.joints_ahead.clone()
    exact_ahead[:, :-1, 0] = target[:, 1:]
    exact_ahead[:, :-1, 0, 0] += 0.1  # the same error one horizon later
    out = SarnnOutput(**{**out.__dict__, "joints_ahead": exact_ahead})
    plain = prediction_loss(out, images, target, LossWeights(image=0.0, attention=0.0, angle=1.0, torque=1.0))
    heavy = LossWeights(image=0.0, attention=0.0, angle=1.0, torque=1.0, angle_channels=(6.0,) + (1.0,) * 13)
    weighted = prediction_loss(out, images, target, heavy)
    # channel 0 weighs 6 of a total of 19 spread over 14 channels: 6·14/19 its plain share
    assert weighted.angle.item() == pytest.approx(plain.angle.item() * 6 * 14 / 19, rel=1e-5)
    assert weighted.joint.item() == pytest.approx(plain.joint.item()) and weighted.torque == plain.torque
    assert (weighted.total - weighted.angle).item() == pytest.approx(
        (plain.total - plain.angle).item() * 6 * 14 / 19, rel=1e-4)  # the later horizon is weighted alike
    even = LossWeights(image=0.0, attention=0.0, angle=1.0, torque=1.0, angle_channels=(2.0,) * 14)
    assert prediction_loss(out, images, target, even).angle.item() == pytest.approx(plain.angle.item())
    for bad in ((-1.0,) + (1.0,) * 13, (0.0,) * 14, (float("inf"),) * 14):
        with pytest.raises(ValueError, match="angle_channels"):
            LossWeights(angle_channels=bad)
    with pytest.raises(ValueError, match="3 weights for 14"):
        prediction_loss(out, images, target, LossWeights(angle_channels=(1.0, 1.0, 1.0)))


def test_the_placement_term_is_the_readouts_squared_error_summed_over_its_channels_and_averaged_over_steps():
    """LossWeights.placement: a PlacementReadout of the LSTM state against the episode's
    placement at every step; it adds w × that to the total and needs both inputs."""
    from policy.model.sarnn import PlacementReadout

    model = _model()
    images, right0, joints = _inputs()
    out = model(images, right0, joints, decode_images=False)
    assert out.hidden.shape == (B, T, model.config.hidden_size)
    readout = PlacementReadout(model.config.hidden_size)
    predicted = readout(out.hidden)
    placement = torch.tensor([[2.0, -1.0, 3.0]] * B)
    off = LossWeights(image=0.0, angle=0.0, torque=0.0, attention=0.0)  # nothing but the placement term
    on = LossWeights(image=0.0, angle=0.0, torque=0.0, attention=0.0, placement=0.5)
    plain = prediction_loss(out, images, joints, off)
    terms = prediction_loss(out, images, joints, on, placement_predicted=predicted, placement_cm=placement)
    expected = ((predicted - placement[:, None]) ** 2).sum(-1).mean()
    assert terms.placement.item() == pytest.approx(expected.item()) and expected.item() > 1.0
    assert (terms.total - plain.total).item() == pytest.approx(0.5 * expected.item(), rel=1e-5)
    terms.total.backward()
    assert model.left_attention.parameters().__next__().grad.abs().sum() > 0  # it reaches the visual path
    with pytest.raises(ValueError, match="placement term"):
        prediction_loss(out, images, joints, on)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            LossWeights(placement=bad)


def test_configs_written_before_the_joint_prior_and_loss_split_still_read():
    assert ModelConfig.model_validate({"joint_residual": True}).joint_prediction == "change"
    assert ModelConfig.model_validate({"joint_residual": False}).joint_prediction == "absolute"
    old = LossWeights.model_validate({"image": 1.0, "joint": 2.0, "attention": 0.5})
    assert (old.angle, old.torque, old.attention) == (2.0, 2.0, 0.5)
    # configs from before action chunks: one step, and the head keeps its old shape
    before = ModelConfig.model_validate({"kind": "sknet", "joint_prediction": "absolute"})
    assert before.joint_horizon == 1
    assert SARNN(before).joint_head.weight.shape == (28, before.hidden_size)


@pytest.mark.parametrize("kind", ["sknet", "baseline"])
def test_the_stepped_recurrence_equals_the_batched_lstm_when_it_reads_only_the_recording(kind):
    """The mixed-input path steps an LSTM cell by hand; with α = 1 it must be nn.LSTM's result."""
    model = _model(kind)
    images, right0, joints = _inputs()
    with torch.no_grad():
        batched = model(images, right0, joints, decode_images=False)
        visual = torch.cat([batched.points_left.reshape(B, T, -1),
                            batched.points_right.reshape(B, 1, -1).expand(B, T, -1)], dim=-1)
        hidden, sk_a, _, state = model._mixed_recurrence(visual, joints, None, 1.0)
    assert torch.allclose(model.joint_head(hidden), batched.joints, atol=1e-5)
    assert torch.allclose(state[0], batched.state[0], atol=1e-5)
    if kind == "sknet":
        assert torch.allclose(sk_a, batched.sk_a, atol=1e-6)


def test_the_stepped_recurrence_continues_a_carried_state():
    """Closed-loop style: the first half batched, its (h, c) carried into the stepped second half."""
    model = _model()
    images, right0, joints = _inputs()
    half = T // 2
    with torch.no_grad():
        whole = model(images, right0, joints, decode_images=False)
        first = model(images[:, :half], right0, joints[:, :half], decode_images=False)
        visual = torch.cat([whole.points_left[:, half:].reshape(B, T - half, -1),
                            whole.points_right.reshape(B, 1, -1).expand(B, T - half, -1)], dim=-1)
        hidden, _, _, state = model._mixed_recurrence(visual, joints[:, half:], first.state, 1.0)
    assert torch.allclose(model.joint_head(hidden), whole.joints[:, half:], atol=1e-5)
    assert torch.allclose(state[0], whole.state[0], atol=1e-5)
    assert torch.allclose(state[1], whole.state[1], atol=1e-5)


def test_mixed_input_reads_the_models_own_predictions_and_backpropagates_through_them():
    model = _model()
    images, right0, joints = _inputs()
    teacher = model(images, right0, joints, decode_images=False)
    mixed = model(images, right0, joints, decode_images=False, joint_input_mix=0.5)
    # the first step reads only the recording; later steps read part prediction
    assert torch.allclose(mixed.joints[:, 0], teacher.joints[:, 0], atol=1e-6)
    assert (mixed.joints[:, 1:] - teacher.joints[:, 1:]).abs().max() > 1e-4
    # teacher forced, the joint head's bias reaches the last output only directly (gradient 1);
    # mixed, also through every fed-back prediction before it
    bias = model.joint_head.bias
    teacher.joints[:, -1].sum().backward()
    assert torch.allclose(bias.grad, torch.full_like(bias, float(B)))
    bias.grad = None
    mixed.joints[:, -1].sum().backward()
    assert (bias.grad - float(B)).abs().max() > 1e-3


def test_mixed_input_needs_the_absolute_joint_head():
    model = _model(joint_prediction="change")
    images, right0, joints = _inputs()
    with pytest.raises(ValueError, match="absolute joint head"):
        model(images, right0, joints, joint_input_mix=0.8)


def test_sknet_branch_maps_give_the_convolutions_result_and_gradients():
    torch.manual_seed(3)
    sk = SelectiveKernel(14, 2, 8, 0.01)
    joints = torch.rand(5, 28)
    by_conv = sk(joints)
    by_maps = sk(joints, sk.branch_maps())
    assert torch.allclose(by_maps.features, by_conv.features, atol=1e-6)
    assert torch.allclose(by_maps.a, by_conv.a, atol=1e-6)
    by_conv.features.sum().backward()
    conv_grad = sk.branch5.weight.grad.clone()
    sk.zero_grad()
    sk(joints, sk.branch_maps()).features.sum().backward()
    assert torch.allclose(sk.branch5.weight.grad, conv_grad, atol=1e-5)


def test_a_multi_step_head_commands_its_first_step_and_learns_the_later_ones():
    """joint_horizon H: J(t+1) is the output (and the closed-loop command), J(t+2..t+H) are
    trained against the recording shifted by 1..H-1 steps."""
    model = _model(joint_horizon=3)
    images, right0, joints = _inputs()
    out = model(images, right0, joints, decode_images=False)
    assert out.joints.shape == (B, T, 28) and out.joints_ahead.shape == (B, T, 2, 28)
    next_joints = torch.rand(B, T, 28)
    weights = LossWeights(image=1.0, angle=5.0, torque=0.5, attention=1.0)

    def extra(ahead: torch.Tensor) -> torch.Tensor:
        terms = prediction_loss(SarnnOutput(**{**out.__dict__, "joints_ahead": ahead}), images, next_joints, weights)
        base = (weights.image * terms.image + weights.angle * terms.angle + weights.torque * terms.torque
                + weights.attention * terms.attention)
        return terms.total - base

    # J(t+1+h) is the target of horizon h: on it, nothing is added
    exact = out.joints_ahead.detach().clone()
    for h in (1, 2):
        exact[:, :-h, h - 1] = next_joints[:, h:]
    assert extra(exact).abs() < 1e-6
    # off by 0.1 in every angle and 0.2 in every torque: the angle and torque weights, averaged over 2 horizons
    off = exact.clone()
    off[..., :14] += 0.1
    off[..., 14:] += 0.2
    torch.testing.assert_close(extra(off), torch.tensor(weights.angle * 0.01 + weights.torque * 0.04))
    # the head's output is H blocks of 28 in horizon order, and the first is the one commanded
    pinned = _model(joint_horizon=3)
    with torch.no_grad():
        pinned.joint_head.weight.zero_()
        pinned.joint_head.bias.copy_(torch.arange(3.0).repeat_interleave(28))
        blocks = pinned(images, right0, joints, decode_images=False)
    assert torch.all(blocks.joints == 0.0)
    assert torch.all(blocks.joints_ahead[:, :, 0] == 1.0) and torch.all(blocks.joints_ahead[:, :, 1] == 2.0)
    # the closed-loop step gives the same first step as the sequence pass
    with torch.no_grad():
        points_right = model.attention_points(right0[:1], right=True)[0]
        step = model.step(images[0, 0], joints[0, 0], points_right)
    assert torch.allclose(step.joints, out.joints[0, 0], atol=1e-5)
    with pytest.raises(ValueError, match="absolute joint head"):
        ModelConfig(joint_horizon=3, joint_prediction="change")


@pytest.mark.parametrize("right_point_norm", [False, True])
def test_the_point_skip_adds_the_points_linear_map_to_the_joint_head_in_training_and_closed_loop_alike(right_point_norm):
    """``point_skip``: y_J = head(h) + skip(points) in the batched pass (every horizon), the
    hand-stepped recurrence and ``SARNN.step``, reading the right points as the LSTM does; it
    starts at zero (the same function as without it) and trains."""
    plain = _model(joint_horizon=3, right_point_norm=right_point_norm)
    skip = _model(joint_horizon=3, right_point_norm=right_point_norm, point_skip=True)
    images, right0, joints = _inputs(b=1)
    if right_point_norm:  # statistics unlike the defaults, so raw and standardised points differ
        plain.fit_right_point_norm(torch.cat([right0, _inputs(b=3, seed=5)[1]]))
    skip.load_state_dict({**plain.state_dict(), **{n: p for n, p in skip.state_dict().items() if "point_skip" in n}})
    with torch.no_grad():
        assert torch.equal(skip(images, right0, joints, decode_images=False).joints,
                           plain(images, right0, joints, decode_images=False).joints)  # zero at the start
        skip.point_skip.weight.normal_(0.0, 0.5)
        whole = skip(images, right0, joints, decode_images=False)
        visual = torch.cat([whole.points_left.reshape(1, T, -1),
                            skip.right_point_input(whole.points_right).reshape(1, 1, -1).expand(1, T, -1)], dim=-1)
        base = plain(images, right0, joints, decode_images=False)
        added = skip.point_skip(visual).reshape(1, T, 3, 28)
        assert torch.allclose(whole.joints, base.joints + added[:, :, 0], atol=1e-5)
        assert torch.allclose(whole.joints_ahead, base.joints_ahead + added[:, :, 1:], atol=1e-5)
        assert (whole.joints - base.joints).abs().max() > 1e-2  # the skip is read, not dropped
        hidden, _, _, _ = skip._mixed_recurrence(visual, joints, None, 1.0)
        assert torch.allclose(skip._joint_outputs(hidden, visual)[0], whole.joints, atol=1e-5)
        state, points_right = None, whole.points_right[0]
        for t in range(T):
            out = skip.step(images[0, t], joints[0, t], points_right, state)
            state = out.state
            assert torch.allclose(out.joints, whole.joints[0, t], atol=1e-5)
        # fed its own commands (α = 0), each step reads the previous step's output, skip included
        fed = skip(images, right0, joints, decode_images=False, joint_input_mix=0.0)
        replayed = skip(images, right0, torch.cat([joints[:, :1], fed.joints[:, :-1]], dim=1), decode_images=False)
        assert torch.allclose(replayed.joints, fed.joints, atol=1e-5)
    loss = skip(images, right0, joints, decode_images=False).joints.sum()
    loss.backward()
    assert skip.point_skip.weight.grad.abs().sum() > 0
