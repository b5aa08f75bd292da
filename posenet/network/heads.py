"""Per-point prediction heads: shared MLPs (1x1 convolutions over the points)."""

from __future__ import annotations

import torch
from torch import nn

from posenet.network.layers import conv_bn_act


class PointHead(nn.Module):
    """(B, C, N) -> (B, out, N): ``layers`` x (1x1 conv, BN, ReLU) of ``width``, then a linear 1x1 conv."""

    def __init__(self, in_channels: int, out_channels: int, width: int = 128, layers: int = 3) -> None:
        super().__init__()
        if layers < 0 or width < 1:
            raise ValueError(f"PointHead: need layers >= 0 and width >= 1, got {layers}, {width}")
        mods: list[nn.Module] = []
        c = in_channels
        for _ in range(layers):
            mods.append(conv_bn_act(c, width, 1, 1, "relu"))
            c = width
        mods.append(nn.Conv1d(c, out_channels, 1))
        self.net = nn.Sequential(*mods)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class PoseHeads(nn.Module):
    """The three FFB6D heads on the fused per-point features (B, C, N).

    Returns ``seg_logits`` (B, num_classes, N), ``ctr_offsets`` (B, N, 3) and
    ``kp_offsets`` (B, N, num_keypoints, 3); offsets are point minus target, in metres.
    """

    def __init__(self, in_channels: int, num_classes: int, num_keypoints: int = 8, width: int = 128, layers: int = 3) -> None:
        super().__init__()
        self.num_keypoints = num_keypoints
        self.seg = PointHead(in_channels, num_classes, width, layers)
        self.ctr = PointHead(in_channels, 3, width, layers)
        self.kp = PointHead(in_channels, 3 * num_keypoints, width, layers)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        B, _, N = x.shape
        ctr = self.ctr(x).transpose(1, 2)
        kp = self.kp(x).view(B, self.num_keypoints, 3, N).permute(0, 3, 1, 2)
        return {"seg_logits": self.seg(x), "ctr_offsets": ctr.contiguous(), "kp_offsets": kp.contiguous()}
