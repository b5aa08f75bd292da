"""FFB6D's bidirectional fusion between an image feature map and point features.

Neighbours are found in 3D, using the pixels of the feature map back-projected through
the depth image (``xyz_map`` sampled at the map's stride):

* pixel -> point: each point max-pools the features of its ``k`` nearest valid pixels,
  a 1x1 convolution maps them to the point width, they are concatenated with the point's
  own features and a 1x1 convolution fuses the two;
* point -> pixel: each pixel takes (through a 1x1 convolution) the features of its
  nearest point, then concatenation and a 1x1 convolution likewise. Pixels without depth
  have no 3D position: they receive zeros.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from posenet.network.layers import conv_bn_act
from posenet.network.neighbors import DEFAULT_CHUNK_ELEMENTS, gather_neighbors, knn, pixel_grid_xyz


@dataclass
class FusionLinks:
    """Neighbour links between one feature map (h x w) and one point level (Q points).

    Attributes:
        pixel_to_point: (B, Q, k) flat pixel indices (into h*w) of each point's nearest valid pixels.
        point_to_pixel: (B, h*w) index of each pixel's nearest point.
        pixel_valid: (B, h*w) bool, pixels with depth.
    """

    pixel_to_point: torch.Tensor
    point_to_pixel: torch.Tensor
    pixel_valid: torch.Tensor


@torch.no_grad()
def fusion_links(
    xyz_map: torch.Tensor,
    stride: int,
    points: torch.Tensor,
    k: int,
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
) -> FusionLinks:
    """Links between the stride-``stride`` pixel grid of ``xyz_map`` (B, 3, H, W) and
    ``points`` (B, Q, 3) (camera frame, metres)."""
    pix, valid = pixel_grid_xyz(xyz_map, stride)
    k_eff = min(k, pix.shape[1])
    p2p = knn(points, pix, k_eff, ref_valid=valid, chunk_elements=chunk_elements)
    nearest = knn(pix, points, 1, chunk_elements=chunk_elements)[..., 0]
    return FusionLinks(p2p, nearest, valid)


class BidirectionalFusion(nn.Module):
    """Fuse (B, Cr, h, w) image features and (B, Cp, Q) point features both ways."""

    def __init__(self, rgb_channels: int, point_channels: int) -> None:
        super().__init__()
        self.rgb_to_point = conv_bn_act(rgb_channels, point_channels, 1, 1, "relu")
        self.point_fuse = conv_bn_act(2 * point_channels, point_channels, 1, 1, "relu")
        self.point_to_rgb = conv_bn_act(point_channels, rgb_channels, 1, 1, "relu")
        self.rgb_fuse = conv_bn_act(2 * rgb_channels, rgb_channels, 2, 1, "relu")

    def forward(
        self, rgb: torch.Tensor, points: torch.Tensor, links: FusionLinks
    ) -> tuple[torch.Tensor, torch.Tensor]:
        B, Cr, h, w = rgb.shape
        if links.point_to_pixel.shape[1] != h * w:
            raise ValueError(
                f"fusion: links are for {links.point_to_pixel.shape[1]} pixels but the feature map is {h}x{w}"
            )
        # pixel -> point: max over the k nearest pixels, then 1x1 conv (cheaper than the reverse).
        pooled = gather_neighbors(rgb.flatten(2), links.pixel_to_point).amax(-1)  # (B, Cr, Q)
        new_points = self.point_fuse(torch.cat([points, self.rgb_to_point(pooled)], dim=1))
        # point -> pixel: 1x1 conv on the Q points, then copy to each pixel's nearest point.
        to_pix = self.point_to_rgb(points)  # (B, Cr, Q)
        gathered = to_pix.gather(2, links.point_to_pixel[:, None, :].expand(B, Cr, h * w))
        gathered = gathered * links.pixel_valid[:, None, :].to(gathered.dtype)
        new_rgb = self.rgb_fuse(torch.cat([rgb, gathered.view(B, Cr, h, w)], dim=1))
        return new_rgb, new_points
