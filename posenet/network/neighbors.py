"""Exact k-nearest-neighbour search and feature gathering, in torch, on any device.

Every neighbour index the network needs (RandLA-Net's point neighbourhoods, sub-sampling,
up-sampling, and the pixel <-> point fusion links) is computed here inside ``forward``,
so the caller only provides the image, the depth back-projection and the sampled cloud.

The search is brute force -- squared distances by one matrix product per query chunk and
``topk`` -- which is exact, needs no compiled extension, and is fast on a GPU at FFB6D's
sizes (12800 points, 640x480 pixels). Chunking bounds the memory: at most
``chunk_elements`` distances are held at a time.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

DEFAULT_CHUNK_ELEMENTS = 1 << 24
"""Distances held at once by :func:`knn` (64 MiB in float32)."""


@torch.no_grad()
def knn(
    query: torch.Tensor,
    ref: torch.Tensor,
    k: int,
    ref_valid: torch.Tensor | None = None,
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
    direct_differences: bool | None = None,
) -> torch.Tensor:
    """Indices (B, Q, k) of the ``k`` nearest ``ref`` points of each query, nearest first.

    Args:
        query: (B, Q, 3) points (metres).
        ref: (B, R, 3) candidate points, same frame.
        k: neighbours per query, ``1 <= k <= R``.
        ref_valid: optional (B, R) bool; invalid candidates are never chosen unless a
            sample has fewer than ``k`` valid ones (then the remainder are arbitrary invalid
            indices -- still in range, never NaN).
        chunk_elements: memory bound, distances per chunk (over batch x queries x refs).
        direct_differences: distances from coordinate differences (``cdist`` without
            matrix products) instead of one augmented matrix product. Default: on CUDA,
            where a TF32 matmul setting would otherwise corrupt millimetre distances; the
            product is faster on CPUs, which have no TF32.
    """
    if query.ndim != 3 or ref.ndim != 3 or query.shape[-1] != 3 or ref.shape[-1] != 3:
        raise ValueError(f"knn: query and ref must be (B, Q, 3) and (B, R, 3); got {tuple(query.shape)}, {tuple(ref.shape)}")
    B, Q, _ = query.shape
    R = ref.shape[1]
    if ref.shape[0] != B:
        raise ValueError(f"knn: batch sizes differ ({B} queries, {ref.shape[0]} refs)")
    if not 1 <= k <= R:
        raise ValueError(f"knn: k={k} must be in [1, {R}] (number of reference points)")
    # Centre on the reference mean: |q|^2 + |r|^2 - 2 q.r loses precision far from the
    # origin in float32, and scene points sit about a metre away from the camera.
    centre = ref.mean(1, keepdim=True)
    q = (query - centre).float()
    r = (ref - centre).float()
    out = torch.empty(B, Q, k, dtype=torch.long, device=query.device)
    step = max(1, chunk_elements // max(1, B * R))
    inf = torch.tensor(float("inf"), device=query.device)
    direct = query.is_cuda if direct_differences is None else direct_differences
    # Never under autocast: half-precision distances would pick wrong neighbours.
    with torch.autocast(device_type=query.device.type, enabled=False):
        if direct:
            # Differences, not a matrix product: exact whatever the TF32 matmul setting.
            def dist(qc: torch.Tensor) -> torch.Tensor:
                d = torch.cdist(qc, r, compute_mode="donot_use_mm_for_euclid_dist")
                return d if ref_valid is None else torch.where(ref_valid[:, None, :], d, inf)
        else:
            r_sq = (r * r).sum(-1)  # (B, R)
            if ref_valid is not None:
                r_sq = torch.where(ref_valid, r_sq, inf)
            # |r|^2 - 2 q.r as one product of augmented coordinates [q, 1] . [-2r, |r|^2]
            # (|q|^2 is constant per query row and does not change the ranking).
            r_aug_t = torch.cat([-2.0 * r, r_sq[..., None]], dim=-1).transpose(1, 2).contiguous()

            def dist(qc: torch.Tensor) -> torch.Tensor:
                return torch.bmm(torch.cat([qc, torch.ones_like(qc[..., :1])], dim=-1), r_aug_t)

        for start in range(0, Q, step):
            d = dist(q[:, start : start + step])
            if k == 1:
                out[:, start : start + step, 0] = d.argmin(-1)
            else:
                out[:, start : start + step] = d.topk(k, dim=-1, largest=False, sorted=True).indices
    return out


def gather_neighbors(features: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Features of neighbours: (B, C, R) and indices (B, Q, K) -> (B, C, Q, K)."""
    B, C, _ = features.shape
    _, Q, K = idx.shape
    flat = idx.reshape(B, 1, Q * K).expand(B, C, Q * K)
    return features.gather(2, flat).reshape(B, C, Q, K)


def gather_points(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Coordinates of neighbours: (B, R, D) and indices (B, Q, K) -> (B, Q, K, D)."""
    B, _, D = points.shape
    _, Q, K = idx.shape
    flat = idx.reshape(B, Q * K, 1).expand(B, Q * K, D)
    return points.gather(1, flat).reshape(B, Q, K, D)


@dataclass
class PointPyramid:
    """RandLA-Net's multi-resolution point structure for one batch.

    Level 0 is the input cloud; level ``i + 1`` is the first ``N_i // ratio`` points of
    level ``i``. The cloud arrives randomly ordered (the data module shuffles it), so a
    prefix *is* a uniform random subsample, which is RandLA-Net's random sampling.

    Attributes (``L`` = number of encoder layers):
        xyz: L + 1 tensors (B, N_i, 3).
        neighbors: L tensors (B, N_i, k): the k nearest level-i points of each level-i point.
        pool: L tensors (B, N_{i+1}, k): neighbours (in level i) of the level-(i+1) points,
            max-pooled when going down.
        upsample: L tensors (B, N_i, 1): the nearest level-(i+1) point of each level-i
            point, used to bring features back up.
    """

    xyz: list[torch.Tensor]
    neighbors: list[torch.Tensor]
    pool: list[torch.Tensor]
    upsample: list[torch.Tensor]


def level_sizes(n_points: int, num_layers: int, ratio: int) -> list[int]:
    """Points per level: ``[N, N // r, N // r^2, ...]`` (num_layers + 1 entries)."""
    sizes = [n_points]
    for _ in range(num_layers):
        sizes.append(sizes[-1] // ratio)
    return sizes


@torch.no_grad()
def build_point_pyramid(
    xyz: torch.Tensor,
    num_layers: int,
    ratio: int,
    k: int,
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
) -> PointPyramid:
    """Neighbour, pooling and up-sampling indices of a randomly ordered cloud (B, N, 3)."""
    sizes = level_sizes(xyz.shape[1], num_layers, ratio)
    if sizes[num_layers - 1] < k or sizes[num_layers] < 1:
        raise ValueError(
            f"{xyz.shape[1]} points are too few for {num_layers} layers with sub-sampling ratio {ratio} "
            f"and k={k}: level sizes {sizes} (each level but the last needs >= k points)"
        )
    levels = [xyz[:, :n] for n in sizes]
    neighbors, pool, upsample = [], [], []
    for i in range(num_layers):
        nbr = knn(levels[i], levels[i], k, chunk_elements=chunk_elements)
        neighbors.append(nbr)
        pool.append(nbr[:, : sizes[i + 1]])
        upsample.append(knn(levels[i], levels[i + 1], 1, chunk_elements=chunk_elements))
    return PointPyramid(levels, neighbors, pool, upsample)


def pixel_grid_xyz(xyz_map: torch.Tensor, stride: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Back-projected pixels of a feature map of the given stride.

    ``xyz_map`` (B, 3, H, W) camera-frame metres (0 where depth is invalid) is sampled at
    every ``stride``-th pixel, which gives exactly the ceil(H / stride) x ceil(W / stride)
    grid of the encoder's feature maps. Returns points (B, h*w, 3) and valid (B, h*w).
    """
    sub = xyz_map[:, :, ::stride, ::stride]
    pts = sub.flatten(2).transpose(1, 2)
    return pts, pts[..., 2] > 0
