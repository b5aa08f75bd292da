"""Exact kNN search, gathers and the RandLA point pyramid, against brute-force oracles."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from posenet.network.neighbors import (
    build_point_pyramid,
    gather_neighbors,
    gather_points,
    knn,
    level_sizes,
    pixel_grid_xyz,
)
from posenet.network.resnet import ResNetEncoder


def brute_knn(query: np.ndarray, ref: np.ndarray, k: int, valid: np.ndarray | None = None):
    """Sorted distances (Q, k) and the distance matrix (float64), one query at a time."""
    d = np.sqrt(((query[:, None, :] - ref[None, :, :]) ** 2).sum(-1))
    if valid is not None:
        d[:, ~valid] = np.inf
    return np.sort(d, axis=1)[:, :k], d


def check_knn(idx: torch.Tensor, query: torch.Tensor, ref: torch.Tensor, k: int, valid=None) -> None:
    for b in range(query.shape[0]):
        q = query[b].double().numpy()
        r = ref[b].double().numpy()
        v = None if valid is None else valid[b].numpy()
        ref_d, full = brute_knn(q, r, k, v)
        got = np.take_along_axis(full, idx[b].numpy(), axis=1)
        # Same distances as the brute force (robust to ties), nearest first ...
        np.testing.assert_allclose(got, ref_d, atol=2e-6)
        # ... and no index repeated.
        assert all(len(set(row)) == k for row in idx[b].tolist())


@pytest.mark.parametrize("B,Q,R,k", [(1, 50, 40, 1), (2, 64, 200, 16), (3, 17, 16, 16)])
def test_knn_matches_brute_force(B: int, Q: int, R: int, k: int) -> None:
    g = torch.Generator().manual_seed(Q + R)
    # Scene-like coordinates: a metre away from the camera, centimetre spacing.
    ref = torch.rand(B, R, 3, generator=g) * 0.3 + torch.tensor([0.1, -0.2, 1.0])
    query = torch.rand(B, Q, 3, generator=g) * 0.3 + torch.tensor([0.1, -0.2, 1.0])
    idx = knn(query, ref, k)
    assert idx.shape == (B, Q, k) and idx.dtype == torch.long
    check_knn(idx, query, ref, k)
    # Chunking (here one query row at a time) changes nothing.
    torch.testing.assert_close(knn(query, ref, k, chunk_elements=1), idx)
    # Nor does the GPU path (distances from differences instead of a matrix product).
    check_knn(knn(query, ref, k, direct_differences=True), query, ref, k)


def test_knn_skips_invalid_refs() -> None:
    g = torch.Generator().manual_seed(0)
    ref = torch.rand(2, 100, 3, generator=g)
    query = torch.rand(2, 30, 3, generator=g)
    valid = torch.rand(2, 100, generator=g) > 0.5
    for direct in (False, True):
        idx = knn(query, ref, 5, ref_valid=valid, direct_differences=direct)
        assert valid.gather(1, idx.flatten(1)).all()
        check_knn(idx, query, ref, 5, valid)


def test_knn_validates_arguments() -> None:
    x = torch.zeros(1, 5, 3)
    with pytest.raises(ValueError, match="k=6"):
        knn(x, x, 6)
    with pytest.raises(ValueError, match=r"\(B, Q, 3\)"):
        knn(x[..., :2], x, 1)
    with pytest.raises(ValueError, match="batch"):
        knn(torch.zeros(2, 5, 3), x, 1)


def test_gathers_match_loops() -> None:
    g = torch.Generator().manual_seed(1)
    f = torch.randn(2, 4, 10, generator=g)
    pts = torch.randn(2, 10, 3, generator=g)
    idx = torch.randint(0, 10, (2, 6, 3), generator=g)
    out = gather_neighbors(f, idx)
    outp = gather_points(pts, idx)
    for b in range(2):
        for q in range(6):
            for j in range(3):
                torch.testing.assert_close(out[b, :, q, j], f[b, :, idx[b, q, j]])
                torch.testing.assert_close(outp[b, q, j], pts[b, idx[b, q, j]])


def test_point_pyramid_structure() -> None:
    g = torch.Generator().manual_seed(2)
    xyz = torch.rand(2, 1024, 3, generator=g)
    pyr = build_point_pyramid(xyz, num_layers=4, ratio=4, k=16)
    assert level_sizes(1024, 4, 4) == [1024, 256, 64, 16, 4]
    assert [p.shape[1] for p in pyr.xyz] == [1024, 256, 64, 16, 4]
    for i in range(4):
        # Random sub-sampling is a prefix of the randomly ordered cloud.
        torch.testing.assert_close(pyr.xyz[i + 1], xyz[:, : pyr.xyz[i + 1].shape[1]])
        assert pyr.neighbors[i].shape == (2, pyr.xyz[i].shape[1], 16)
        check_knn(pyr.neighbors[i], pyr.xyz[i], pyr.xyz[i], 16)
        torch.testing.assert_close(pyr.pool[i], pyr.neighbors[i][:, : pyr.xyz[i + 1].shape[1]])
        assert pyr.upsample[i].shape == (2, pyr.xyz[i].shape[1], 1)
        check_knn(pyr.upsample[i], pyr.xyz[i], pyr.xyz[i + 1], 1)
        # A kept point's nearest coarser point is itself.
        n_next = pyr.xyz[i + 1].shape[1]
        assert (pyr.upsample[i][:, :n_next, 0] == torch.arange(n_next)).all()
        # Each point is its own first neighbour.
        assert (pyr.neighbors[i][:, :, 0] == torch.arange(pyr.xyz[i].shape[1])).all()
    with pytest.raises(ValueError, match="too few"):
        build_point_pyramid(xyz[:, :512], num_layers=4, ratio=4, k=16)


@pytest.mark.parametrize("H,W", [(120, 160), (76, 100), (33, 47)])
def test_pixel_grids_match_encoder_feature_maps(H: int, W: int) -> None:
    """The stride-s pixel grid has exactly the shape of the encoder's stride-s maps."""
    xyz = torch.rand(1, 3, H, W) + 0.5
    enc = ResNetEncoder(width=4, blocks=(1, 1, 1, 1)).eval()
    with torch.no_grad():
        feats = enc(torch.zeros(1, 3, H, W))
    for f, s in zip(feats, (4, 8, 8, 8), strict=True):
        pts, valid = pixel_grid_xyz(xyz, s)
        assert pts.shape[1] == f.shape[2] * f.shape[3] == math.ceil(H / s) * math.ceil(W / s)
        assert valid.all()
        # Feature (i, j) of a stride-s map is the pixel (s i, s j) of the image.
        i, j = f.shape[2] - 1, f.shape[3] - 1
        torch.testing.assert_close(pts[0, i * f.shape[3] + j], xyz[0, :, s * i, s * j])
    xyz[0, 2, 0, 0] = 0.0
    assert not pixel_grid_xyz(xyz, 4)[1][0, 0]
