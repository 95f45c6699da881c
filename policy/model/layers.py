"""Building blocks of the visual attention path: conv stacks, spatial softmax and its inverse.

Coordinates are normalised to [0, 1] over the feature map: ``x`` runs along the width
(column), ``y`` along the height (row), (0, 0) is the top-left pixel centre and (1, 1) the
bottom-right one.
"""

from __future__ import annotations

import torch
from torch import nn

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

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """``[N, C, H, W]`` → ``[N, channels[-1], H - 6, W - 6]``."""
        x = images
        for conv in self.convs:
            x = self.act(conv(x))
        return x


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
