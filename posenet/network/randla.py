"""RandLA-Net point encoder/decoder (Hu et al., CVPR 2020), the point branch of FFB6D.

Per layer, a dilated residual block aggregates each point's k-neighbourhood twice with
local spatial encoding (relative position features) and attentive pooling (a learned
softmax over the neighbours); then the cloud is randomly sub-sampled by ``ratio`` and
the features max-pooled over each kept point's neighbourhood. The decoder brings features
back level by level through nearest-neighbour up-sampling, concatenated with the encoder's
skip features, and a 1x1 convolution.

Features are (B, C, N); neighbourhood tensors (B, C, N, K). Neighbour indices come from
:func:`posenet.network.neighbors.build_point_pyramid`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from posenet.network.layers import conv_bn_act
from posenet.network.neighbors import PointPyramid, gather_neighbors, gather_points


def relative_position_encoding(xyz: torch.Tensor, neighbors: torch.Tensor) -> torch.Tensor:
    """(B, 10, N, K): distance, offset, centre and neighbour coordinates of each pair.

    ``xyz`` (B, N, 3) metres; ``neighbors`` (B, N, K) indices into the same cloud.
    """
    nb = gather_points(xyz, neighbors)  # (B, N, K, 3)
    centre = xyz[:, :, None, :].expand_as(nb)
    rel = centre - nb
    dist = torch.linalg.norm(rel, dim=-1, keepdim=True)
    return torch.cat([dist, rel, centre, nb], dim=-1).permute(0, 3, 1, 2).contiguous()


class AttentivePooling(nn.Module):
    """(B, C, N, K) -> (B, out, N): softmax-over-K attention weights, weighted sum, MLP."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.score = nn.Conv2d(in_channels, in_channels, 1, bias=False)
        self.mlp = conv_bn_act(in_channels, out_channels, 1, 1, "leaky")

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        weights = torch.softmax(self.score(f), dim=-1)
        return self.mlp((f * weights).sum(-1))


class LocalFeatureAggregation(nn.Module):
    """Two rounds of (spatial encoding ++ neighbour features) -> attentive pooling.

    Input features have ``d // 2`` channels, output ``d``.
    """

    def __init__(self, d: int) -> None:
        super().__init__()
        h = d // 2
        self.pos1 = conv_bn_act(10, h, 2, 1, "leaky")
        self.pool1 = AttentivePooling(2 * h, h)
        self.pos2 = conv_bn_act(h, h, 2, 1, "leaky")
        self.pool2 = AttentivePooling(2 * h, d)

    def forward(self, xyz: torch.Tensor, f: torch.Tensor, neighbors: torch.Tensor) -> torch.Tensor:
        f_pos = self.pos1(relative_position_encoding(xyz, neighbors))
        f = self.pool1(torch.cat([gather_neighbors(f, neighbors), f_pos], dim=1))
        f_pos = self.pos2(f_pos)
        return self.pool2(torch.cat([gather_neighbors(f, neighbors), f_pos], dim=1))


class DilatedResidualBlock(nn.Module):
    """(B, d_in, N) -> (B, 2 * d_out, N): MLP, local aggregation, MLP plus a shortcut."""

    def __init__(self, d_in: int, d_out: int) -> None:
        super().__init__()
        if d_out < 2 or d_out % 2:
            raise ValueError(f"DilatedResidualBlock: d_out must be even and >= 2, got {d_out}")
        self.mlp1 = conv_bn_act(d_in, d_out // 2, 1, 1, "leaky")
        self.lfa = LocalFeatureAggregation(d_out)
        self.mlp2 = conv_bn_act(d_out, 2 * d_out, 1, 1, None)
        self.shortcut = conv_bn_act(d_in, 2 * d_out, 1, 1, None)

    def forward(self, f: torch.Tensor, xyz: torch.Tensor, neighbors: torch.Tensor) -> torch.Tensor:
        y = self.mlp2(self.lfa(xyz, self.mlp1(f), neighbors))
        return F.leaky_relu(y + self.shortcut(f), 0.2)


def max_pool_neighbors(f: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Max over each query's neighbours: (B, C, R) features, (B, Q, K) indices -> (B, C, Q)."""
    return gather_neighbors(f, idx).amax(-1)


def nearest_upsample(f: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Features of each query's nearest source point: (B, C, R), (B, Q, 1) -> (B, C, Q)."""
    return gather_neighbors(f, idx)[..., 0]


class RandLANet(nn.Module):
    """The point branch: a stem, ``len(d_out)`` encoder blocks and as many decoder layers.

    Attributes:
        encoder_channels: per level ``i + 1`` (after block ``i`` and pooling), ``2 * d_out[i]``.
        decoder_channels: outputs of the decoder layers, from the coarsest to level 0.
    """

    def __init__(self, in_channels: int = 9, stem_channels: int = 8, d_out: Sequence[int] = (32, 64, 128, 256)) -> None:
        super().__init__()
        d_out = [int(d) for d in d_out]
        if len(d_out) < 2:
            raise ValueError(f"RandLANet: need at least 2 layers, got d_out={d_out}")
        self.stem = conv_bn_act(in_channels, stem_channels, 1, 1, "leaky")
        self.encoder = nn.ModuleList()
        d_in = stem_channels
        for d in d_out:
            self.encoder.append(DilatedResidualBlock(d_in, d))
            d_in = 2 * d
        self.encoder_channels = tuple(2 * d for d in d_out)
        L = len(d_out)
        self.decoder = nn.ModuleList()
        dec_ch = []
        prev = self.encoder_channels[-1]
        for j in range(L):
            skip = self.encoder_channels[L - 2 - j] if j < L - 1 else self.encoder_channels[0]
            self.decoder.append(conv_bn_act(prev + skip, skip, 1, 1, "relu"))
            dec_ch.append(skip)
            prev = skip
        self.decoder_channels = tuple(dec_ch)

    @property
    def num_layers(self) -> int:
        return len(self.encoder)

    def forward(self, features: torch.Tensor, pyramid: PointPyramid) -> torch.Tensor:
        """Point features (B, in, N) -> (B, decoder_channels[-1], N), without image fusion."""
        L = self.num_layers
        f = self.stem(features)
        skips = []
        for i in range(L):
            f_enc = self.encoder[i](f, pyramid.xyz[i], pyramid.neighbors[i])
            if i == 0:
                skips.append(f_enc)
            f = max_pool_neighbors(f_enc, pyramid.pool[i])
            skips.append(f)
        for j in range(L):
            level = L - 1 - j
            f = self.decoder[j](torch.cat([skips[level], nearest_upsample(f, pyramid.upsample[level])], dim=1))
        return f
