"""PSPNet-style pyramid pooling module and the up-sampling decoder of the RGB branch.

Pyramid pooling: the stride-8 feature map is average-pooled to ``b x b`` grids
(``bins = (1, 2, 3, 6)``), each passed through a 1x1 convolution, bilinearly up-sampled back
and concatenated with the input; a 1x1 convolution mixes them into ``out_channels``. It
gives every pixel (and, through fusion, every point) a view of the whole scene.

The decoder then goes back to full resolution in three fused stages plus a final one
(FFB6D's layout): stride 8 -> 4 (3x3 conv), 4 -> 2 (3x3 conv), a 1x1 refinement at
stride 2, and 2 -> 1 (3x3 conv), whose output is gathered at the sampled pixels.
Up-sampling targets explicit sizes (ceil(H / stride)), so any image size works.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from posenet.network.layers import conv_bn_act


class PyramidPooling(nn.Module):
    """(B, C, h, w) -> (B, out_channels, h, w) with global context at several scales."""

    def __init__(self, in_channels: int, out_channels: int, bins: Sequence[int] = (1, 2, 3, 6)) -> None:
        super().__init__()
        if not bins or min(bins) < 1:
            raise ValueError(f"PyramidPooling: bins must be positive grid sizes, got {tuple(bins)}")
        self.bins = tuple(int(b) for b in bins)
        # No batch norm on the pooled grids: a 1x1 grid of a single image has one value per
        # channel, which batch statistics cannot normalise.
        self.branches = nn.ModuleList(
            nn.Sequential(nn.AdaptiveAvgPool2d(b), nn.Conv2d(in_channels, in_channels, 1), nn.ReLU(inplace=True))
            for b in self.bins
        )
        self.fuse = conv_bn_act(in_channels * (len(self.bins) + 1), out_channels, 2, 1, "relu")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        pooled = [F.interpolate(br(x), size=size, mode="bilinear", align_corners=False) for br in self.branches]
        return self.fuse(torch.cat(pooled + [x], dim=1))


class UpBlock(nn.Module):
    """Bilinear up-sampling to a given size, then 3x3 conv + BN + PReLU."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = conv_bn_act(in_channels, out_channels, 2, 3, "prelu")

    def forward(self, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        if tuple(x.shape[-2:]) != tuple(size):
            x = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
        return self.conv(x)


class PSPDecoder(nn.Module):
    """The RGB decoder: three fusion stages (strides 4, 2, 2) and a final stride-1 stage.

    ``channels = (c0, c1, c2)`` are the outputs of the three fusion stages; the final
    stage keeps ``c2``. ``stage(i, x, size)`` runs stage ``i`` (0..3) to ``size``.
    """

    strides = (4, 2, 2, 1)

    def __init__(self, in_channels: int, channels: Sequence[int] = (256, 64, 64), dropout: float = 0.15) -> None:
        super().__init__()
        if len(channels) != 3 or min(channels) < 1:
            raise ValueError(f"PSPDecoder: channels must be 3 positive widths, got {tuple(channels)}")
        c0, c1, c2 = (int(c) for c in channels)
        self.up1 = UpBlock(in_channels, c0)
        self.up2 = UpBlock(c0, c1)
        self.refine = conv_bn_act(c1, c2, 2, 1, "relu")
        self.up3 = UpBlock(c2, c2)
        self.drop = nn.Dropout2d(dropout) if dropout > 0 else nn.Identity()
        self.out_channels = (c0, c1, c2, c2)

    def stage(self, i: int, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        if i == 0:
            return self.drop(self.up1(x, size))
        if i == 1:
            return self.drop(self.up2(x, size))
        if i == 2:
            return self.refine(x)
        if i == 3:
            return self.up3(x, size)
        raise IndexError(f"PSPDecoder has stages 0..3, got {i}")
