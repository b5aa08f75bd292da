"""Pixel <-> point fusion: link indices against a brute-force search over explicit pixel
loops, and the fusion module against a slow per-point reference."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from posenet.network.fusion import BidirectionalFusion, fusion_links
from posenet.network.synthetic import synthetic_box_batch


def brute_force_links(xyz_map: np.ndarray, stride: int, points: np.ndarray, k: int):
    """For one sample: the stride grid by explicit (v, u) loops, then exhaustive search."""
    _, H, W = xyz_map.shape
    pix, valid = [], []
    for v in range(0, H, stride):
        for u in range(0, W, stride):
            p = xyz_map[:, v, u].astype(np.float64)
            pix.append(p)
            valid.append(p[2] > 0)
    pix = np.array(pix)
    valid = np.array(valid)
    d = np.linalg.norm(points[:, None, :].astype(np.float64) - pix[None], axis=-1)  # (Q, P)
    d_valid = np.where(valid[None], d, np.inf)
    knn_d = np.sort(d_valid, axis=1)[:, :k]
    nearest_d = d.min(axis=0)  # (P,): each pixel's nearest point distance
    return pix, valid, d, knn_d, nearest_d


@pytest.mark.parametrize("stride", [1, 2, 4, 8])
def test_fusion_links_match_brute_force(stride: int) -> None:
    batch = synthetic_box_batch(2, 48, 64, 256, n_objects=2, seed=stride)
    xyz_map = batch["xyz_map"].clone()
    # Knock out some depth so that invalid pixels are exercised.
    xyz_map[:, :, 5:20, 10:30] = 0.0
    points = batch["cloud"][:, :64, :3]
    k = 16
    links = fusion_links(xyz_map, stride, points, k)
    h, w = -(-48 // stride), -(-64 // stride)
    assert links.pixel_to_point.shape == (2, 64, k)
    assert links.point_to_pixel.shape == (2, h * w)
    for b in range(2):
        pix, valid, d, knn_d, nearest_d = brute_force_links(xyz_map[b].numpy(), stride, points[b].numpy(), k)
        np.testing.assert_array_equal(links.pixel_valid[b].numpy(), valid)
        p2p = links.pixel_to_point[b].numpy()
        assert valid[p2p].all()  # only pixels with depth are pooled
        got = np.take_along_axis(d, p2p, axis=1)
        np.testing.assert_allclose(got, knn_d, atol=2e-6)
        n = links.point_to_pixel[b].numpy()
        np.testing.assert_allclose(d[n, np.arange(d.shape[1])], nearest_d, atol=2e-6)


class SlowFusion:
    """Reference forward of BidirectionalFusion with per-point / per-pixel Python loops."""

    def __init__(self, m: BidirectionalFusion) -> None:
        self.m = m

    def __call__(self, rgb, pts, links):
        B, Cr, h, w = rgb.shape
        Q = pts.shape[2]
        flat = rgb.flatten(2)
        pooled = torch.zeros(B, Cr, Q)
        for b in range(B):
            for q in range(Q):
                nb = links.pixel_to_point[b, q]
                pooled[b, :, q] = flat[b][:, nb].max(dim=1).values
        new_pts = self.m.point_fuse(torch.cat([pts, self.m.rgb_to_point(pooled)], 1))
        to_pix = self.m.point_to_rgb(pts)
        g = torch.zeros(B, Cr, h * w)
        for b in range(B):
            for p in range(h * w):
                if links.pixel_valid[b, p]:
                    g[b, :, p] = to_pix[b, :, links.point_to_pixel[b, p]]
        new_rgb = self.m.rgb_fuse(torch.cat([rgb, g.view(B, Cr, h, w)], 1))
        return new_rgb, new_pts


def test_fusion_module_matches_slow_reference() -> None:
    torch.manual_seed(0)
    batch = synthetic_box_batch(2, 24, 32, 128, n_objects=2, seed=5)
    xyz_map = batch["xyz_map"].clone()
    xyz_map[0, :, :4, :] = 0.0
    points = batch["cloud"][:, :40, :3]
    links = fusion_links(xyz_map, 4, points, 8)
    m = BidirectionalFusion(rgb_channels=6, point_channels=5)
    # Train a step's worth of BN statistics, then compare in eval mode (deterministic).
    rgb = torch.randn(2, 6, 6, 8)
    pts = torch.randn(2, 5, 40)
    m.train()
    m(rgb, pts, links)
    m.eval()
    with torch.no_grad():
        got_rgb, got_pts = m(rgb, pts, links)
        ref_rgb, ref_pts = SlowFusion(m)(rgb, pts, links)
    assert got_rgb.shape == (2, 6, 6, 8) and got_pts.shape == (2, 5, 40)
    torch.testing.assert_close(got_rgb, ref_rgb)
    torch.testing.assert_close(got_pts, ref_pts)


def test_fusion_rejects_mismatched_links() -> None:
    batch = synthetic_box_batch(1, 24, 32, 64, n_objects=1, seed=1)
    links = fusion_links(batch["xyz_map"], 4, batch["cloud"][:, :16, :3], 4)
    m = BidirectionalFusion(3, 4)
    with pytest.raises(ValueError, match="feature map"):
        m(torch.randn(1, 3, 12, 16), torch.randn(1, 4, 16), links)
