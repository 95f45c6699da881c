"""Building blocks of the visual attention path: conv stacks, spatial softmax and its inverse.

Coordinates are normalised to [0, 1] over the feature map: ``x`` runs along the width
(column), ``y`` along the height (row), (0, 0) is the top-left pixel centre and (1, 1) the
bottom-right one.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from policy.model import cpu

KERNEL_SIZE = 3


def conv_output_size(image_size_px: int, layers: int = 3) -> int:
    """Side of the feature map after ``layers`` 3×3 convolutions with stride 1 and no padding."""
    size = image_size_px - layers * (KERNEL_SIZE - 1)
    if size < 1:
        raise ValueError(f"a {image_size_px}px image is too small for {layers} 3x3 convolutions")
    return size


def position_grid(height: int, width: int) -> torch.Tensor:
    """Normalised (x, y) of every pixel, row-major: shape ``[height * width, 2]``."""
    ys = torch.linspace(0.0, 1.0, height)
    xs = torch.linspace(0.0, 1.0, width)
    grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([grid_x.reshape(-1), grid_y.reshape(-1)], dim=-1)


class ConvStack(nn.Module):
    """Three 3×3 convolutions, stride 1, padding 0, each followed by a leaky ReLU.

    Args:
        in_channels: Channels of the input image (3 for RGB).
        channels: Output channels of the three layers.
        negative_slope: Leaky ReLU slope.
    """

    def __init__(self, in_channels: int, channels: tuple[int, int, int], negative_slope: float) -> None:
        super().__init__()
        previous, convs = in_channels, []
        for out in channels:
            convs.append(nn.Conv2d(previous, out, KERNEL_SIZE, stride=1, padding=0))
            previous = out
        self.convs = nn.ModuleList(convs)
        self.act = nn.LeakyReLU(negative_slope, inplace=True)
        self.fused = True  # one oneDNN call per layer where the build has it (a speed switch)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """``[N, C, H, W]`` → ``[N, channels[-1], H - 6, W - 6]``."""
        x = images
        for conv in self.convs:
            x = conv3x3(x, conv, self.act.negative_slope, self.fused)
        return x


def _fusable(images: torch.Tensor, conv: nn.Conv2d | nn.ConvTranspose2d) -> bool:
    """The layer and input are what :class:`_Conv3x3Function` is written for."""
    geometry = (conv.kernel_size == (KERNEL_SIZE, KERNEL_SIZE) and conv.stride == (1, 1) and conv.padding == (0, 0)
                and conv.dilation == (1, 1) and conv.groups == 1 and conv.bias is not None
                and conv.padding_mode == "zeros" and tuple(conv.output_padding) == (0, 0))
    return geometry and images.device.type == "cpu" and images.dim() == 4


def _fused_conv3x3(images: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, transposed: bool,
                   negative_slope: float | None) -> torch.Tensor:
    attr, scalars = ("none", []) if negative_slope is None else ("leaky_relu", [negative_slope])
    if transposed:
        return torch.ops.mkldnn._convolution_transpose_pointwise(
            images, weight, bias, [0, 0], [0, 0], [1, 1], [1, 1], 1, attr, scalars, "")
    return torch.ops.mkldnn._convolution_pointwise(images, weight, bias, [0, 0], [1, 1], [1, 1], 1, attr, scalars, "")


class _Conv3x3Function(torch.autograd.Function):
    """A 3×3 convolution or transposed convolution (stride 1, no padding), optionally followed
    by a leaky ReLU, as one oneDNN call.

    Why not ``conv`` then ``leaky_relu_``: the fused call skips a pass over the activations
    (measured 1.6 against 2.7 ms for a 96-image bfloat16 chunk of the 8→16 layer), and
    PyTorch's own backward reduces a bfloat16 channels-last transposed convolution's bias
    gradient through a slow path (~5 of its ~20 ms); for those it is a plain sum here. The
    leaky ReLU's backward reads the output's sign, which is the input's for a positive slope.
    """

    @staticmethod
    def forward(ctx, images: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, transposed: bool,
                negative_slope: float | None) -> torch.Tensor:
        out = _fused_conv3x3(images, weight, bias, transposed, negative_slope)
        ctx.save_for_backward(images, weight, out)
        ctx.transposed, ctx.negative_slope = transposed, negative_slope
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        images, weight, out = ctx.saved_tensors
        if ctx.negative_slope is not None:
            grad = torch.ops.aten.leaky_relu_backward(grad, out, ctx.negative_slope, True)
        needs = ctx.needs_input_grad
        # oneDNN's own bias reduction is fast for a convolution, slow for a transposed one
        own_bias = needs[2] and not ctx.transposed
        grad_images, grad_weight, grad_bias = torch.ops.aten.convolution_backward(
            grad, images, weight, [grad.shape[1]], [1, 1], [0, 0], [1, 1], ctx.transposed, [0, 0], 1,
            [needs[0], needs[1], own_bias])
        if needs[2] and ctx.transposed:
            grad_bias = grad.sum((0, 2, 3))
        return grad_images, grad_weight, grad_bias, None, None


def conv3x3(images: torch.Tensor, conv: nn.Conv2d | nn.ConvTranspose2d, negative_slope: float | None,
            fused: bool = True) -> torch.Tensor:
    """``conv`` (3×3, stride 1, no padding, with bias) on ``images``, then a leaky ReLU unless
    ``negative_slope`` is None.

    Training passes (gradients on) with ``fused`` run :class:`_Conv3x3Function` where the build
    has oneDNN's fused ops; other passes run PyTorch's modules (on one closed-loop image the
    fused call's per-call costs outweigh its gain: measured 1.6 against 1.5 ms a step). Under
    CPU autocast the inputs are cast as autocast would cast them; a bfloat16 pass on a CPU
    without bf16 convolutions (:func:`policy.model.cpu.bf16_supported`) runs PyTorch's modules."""
    transposed = isinstance(conv, nn.ConvTranspose2d)
    weight, bias = conv.weight, conv.bias
    fusable = fused and torch.is_grad_enabled() and cpu.fused_convolutions_available() and _fusable(images, conv)
    dtype = torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else images.dtype
    # oneDNN's fused bf16 call raises on a CPU without bf16 kernels; PyTorch's modules run there
    runnable = dtype == torch.float32 or (dtype == torch.bfloat16 and cpu.bf16_supported())
    if not (fusable and runnable and weight.dtype in (torch.float32, dtype)):
        out = conv(images)
        return out if negative_slope is None else F.leaky_relu(out, negative_slope, inplace=True)
    with torch.autocast("cpu", enabled=False):
        return _Conv3x3Function.apply(images.to(dtype), weight.to(dtype), bias.to(dtype), transposed, negative_slope)


class ImageDecoder(nn.Sequential):
    """Three 3×3 transposed convolutions (stride 1, no padding) back to the image size.

    The last layer is linear: it regresses pixel values in [0, 1].

    Args:
        in_channels: Channels of the heatmap-weighted feature map.
        channels: Output channels of the first two layers.
        out_channels: Image channels (3).
        negative_slope: Leaky ReLU slope.
    """

    def __init__(self, in_channels: int, channels: tuple[int, int], out_channels: int, negative_slope: float) -> None:
        c1, c2 = channels
        super().__init__(
            nn.ConvTranspose2d(in_channels, c1, KERNEL_SIZE, stride=1, padding=0),
            nn.LeakyReLU(negative_slope, inplace=True),
            nn.ConvTranspose2d(c1, c2, KERNEL_SIZE, stride=1, padding=0),
            nn.LeakyReLU(negative_slope, inplace=True),
            nn.ConvTranspose2d(c2, out_channels, KERNEL_SIZE, stride=1, padding=0),
        )
        self.fused = True  # see ConvStack.fused

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """``[N, in_channels, h, w]`` → ``[N, out_channels, h + 6, w + 6]``."""
        layers = list(self)
        x = features
        for i in range(0, len(layers), 2):
            activation = layers[i + 1] if i + 1 < len(layers) else None
            x = conv3x3(x, layers[i], activation.negative_slope if activation is not None else None, self.fused)
        return x


class SpatialSoftmax(nn.Module):
    """Feature map → one attention point per channel: the expected pixel position under a
    softmax over all pixels of that channel.

    Args:
        height, width: Feature map size.
        temperature: Divides the features before the softmax; smaller is sharper.
    """

    def __init__(self, height: int, width: int, temperature: float) -> None:
        super().__init__()
        if temperature <= 0:
            raise ValueError(f"temperature must be positive, got {temperature}")
        self.height, self.width, self.temperature = height, width, temperature
        self.register_buffer("grid", position_grid(height, width), persistent=False)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """``[N, C, H, W]`` → points ``[N, C, 2]`` as (x, y) in [0, 1]."""
        n, c, h, w = features.shape
        if (h, w) != (self.height, self.width):
            raise ValueError(f"expected a {self.height}x{self.width} feature map, got {h}x{w}")
        # float32 here even under autocast: dividing by a small temperature amplifies rounding
        logits = features.float().reshape(n, c, h * w) / self.temperature
        return torch.softmax(logits, dim=-1) @ self.grid


class InverseSpatialSoftmax(nn.Module):
    """Attention points → heatmaps: a Gaussian bump ``exp(-d² / heatmap_size)`` per point.

    The bump is separable (a product of one Gaussian along x and one along y), so it is
    built as an outer product rather than over every pixel.

    Args:
        height, width: Heatmap size (the feature map's).
        heatmap_size: Squared-distance scale in normalised units (EIPL's ``heatmap_size``).
    """

    def __init__(self, height: int, width: int, heatmap_size: float) -> None:
        super().__init__()
        if heatmap_size <= 0:
            raise ValueError(f"heatmap_size must be positive, got {heatmap_size}")
        self.heatmap_size = heatmap_size
        self.register_buffer("xs", torch.linspace(0.0, 1.0, width), persistent=False)
        self.register_buffer("ys", torch.linspace(0.0, 1.0, height), persistent=False)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """Points ``[N, C, 2]`` (x, y) → heatmaps ``[N, C, H, W]`` in (0, 1]."""
        gx = torch.exp(-(self.xs - points[..., 0:1]) ** 2 / self.heatmap_size)  # [N, C, W]
        gy = torch.exp(-(self.ys - points[..., 1:2]) ** 2 / self.heatmap_size)  # [N, C, H]
        return gy.unsqueeze(-1) * gx.unsqueeze(-2)
