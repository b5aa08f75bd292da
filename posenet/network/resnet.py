"""ResNet-34-style image encoder with a dilated tail (output stride 8), as in PSPNet/FFB6D.

Our own implementation (no torchvision, no pretrained weights): a 7x7/2 stem and 3x3/2
max-pool (stride 4), then four stages of basic residual blocks with widths
``w, 2w, 4w, 8w``. Stage 2 halves the resolution once more (stride 8); stages 3 and 4 keep
stride 8 and grow the receptive field by dilation 2 and 4 instead, so the fused point
features see a dense 1/8-resolution map. ``blocks = (3, 4, 6, 3)`` and ``w = 64`` is
ResNet-34.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class BasicBlock(nn.Module):
    """Two 3x3 conv-BN layers plus an identity (or 1x1 projection) shortcut, then ReLU."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1, dilation: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, padding=dilation, dilation=dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, padding=dilation, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=False), nn.BatchNorm2d(out_channels)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return self.relu(y + self.shortcut(x))


def _stage(in_c: int, out_c: int, n_blocks: int, stride: int, dilation: int) -> nn.Sequential:
    blocks = [BasicBlock(in_c, out_c, stride, dilation)]
    blocks += [BasicBlock(out_c, out_c, 1, dilation) for _ in range(n_blocks - 1)]
    return nn.Sequential(*blocks)


class ResNetEncoder(nn.Module):
    """Image (B, 3, H, W) -> stem (stride 4) and four stage outputs at strides 4, 8, 8, 8.

    Attributes:
        stage_channels: output channels of the four stages, ``(w, 2w, 4w, 8w)``.
    """

    def __init__(self, width: int = 64, blocks: Sequence[int] = (3, 4, 6, 3), in_channels: int = 3) -> None:
        super().__init__()
        if len(blocks) != 4 or min(blocks) < 1:
            raise ValueError(f"ResNetEncoder: blocks must be 4 positive counts, got {tuple(blocks)}")
        if width < 1:
            raise ValueError(f"ResNetEncoder: width must be positive, got {width}")
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, width, 7, 2, padding=3, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, padding=1),
        )
        w = width
        self.stage_channels = (w, 2 * w, 4 * w, 8 * w)
        self.layer1 = _stage(w, w, blocks[0], stride=1, dilation=1)
        self.layer2 = _stage(w, 2 * w, blocks[1], stride=2, dilation=1)
        self.layer3 = _stage(2 * w, 4 * w, blocks[2], stride=1, dilation=2)
        self.layer4 = _stage(4 * w, 8 * w, blocks[3], stride=1, dilation=4)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        # Zero-init the last BN of each residual branch: every block starts as identity,
        # which trains noticeably better from scratch (no pretrained weights here).
        for m in self.modules():
            if isinstance(m, BasicBlock):
                nn.init.zeros_(m.bn2.weight)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """All four stage outputs (for a standalone use; FFB6D calls the stages one by one)."""
        x = self.stem(x)
        outs = []
        for layer in (self.layer1, self.layer2, self.layer3, self.layer4):
            x = layer(x)
            outs.append(x)
        return outs
