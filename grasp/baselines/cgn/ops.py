"""Point-cloud operations of PointNet++ in plain torch (no compiled extension).

The three neighbourhood operations Contact-GraspNet's set abstraction and feature
propagation layers need, each a pure function of tensors. Points are ``(N, 3)`` float
tensors in one frame (metres); indices are ``int64``. Work is chunked over the query
points so that no ``(M, N)`` distance matrix larger than ``chunk x N`` is held at once.

* :func:`farthest_point_sample`: greedy farthest-point sampling, indices in the order
  they are picked (a prefix of the result is itself a farthest-point sample).
* :func:`ball_query`: the first ``k`` points (in index order) strictly within a radius
  of each centre, short rows padded with their first hit, as PointNet++'s CUDA ball
  query (and torch-cluster's ``radius`` on the GPU) choose them.
* :func:`knn_interpolate`: inverse squared-distance weighted mean of the ``k`` nearest
  known points' features (PointNet++'s feature propagation).
"""

from __future__ import annotations

import torch

_CHUNK = 128
_BLOCK = 1024


def _check_points(name: str, p: torch.Tensor) -> None:
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {tuple(p.shape)}")
    if not p.is_floating_point():
        raise ValueError(f"{name} must be a float tensor, got {p.dtype}")


def farthest_point_sample(points: torch.Tensor, n: int, start: int = 0) -> torch.Tensor:
    """``(n,)`` indices into ``points`` ``(N, 3)``: ``start`` first, then each time the point
    farthest (Euclidean) from all picked so far; ties go to the lowest index.

    Duplicated points may be picked only once every distinct point is (their distance is 0).
    Raises ``ValueError`` unless ``1 <= n <= N`` and ``0 <= start < N``.
    """
    _check_points("points", points)
    N = points.shape[0]
    if not 1 <= n <= N:
        raise ValueError(f"farthest_point_sample: n must be in [1, {N}] for {N} points, got {n}")
    if not 0 <= start < N:
        raise ValueError(f"farthest_point_sample: start must be in [0, {N}), got {start}")
    x, y, z = points.detach().T.contiguous()
    out = torch.empty(n, dtype=torch.int64, device=points.device)
    nearest = torch.full((N,), float("inf"), dtype=points.dtype, device=points.device)
    last = int(start)
    for i in range(n):
        out[i] = last
        # one coordinate at a time, in place: 3-4x faster than ((p - p[last]) ** 2).sum(1)
        d = (x - x[last]).square_()
        d.add_((y - y[last]).square_()).add_((z - z[last]).square_())
        torch.minimum(nearest, d, out=nearest)
        last = int(torch.argmax(nearest))
    return out


def _squared_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``(len(a), len(b))`` squared distances in float64 (``|a|^2 - 2 a.b + |b|^2``: one
    matrix product; in double precision its rounding, ~1e-16 m^2, decides no radius test)."""
    a64, b64 = a.double(), b.double()
    d2 = (a64 * a64).sum(1)[:, None] - 2.0 * (a64 @ b64.T) + (b64 * b64).sum(1)[None, :]
    return d2.clamp_min_(0.0)


def ball_query(points: torch.Tensor, centres: torch.Tensor, radius: float, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Neighbours of each centre: ``(idx (M, k) int64, count (M,) int64)``.

    Row ``j`` of ``idx`` holds, in increasing index order, the first ``k`` indices ``i`` of
    ``points`` ``(N, 3)`` with ``|points[i] - centres[j]|^2 < radius^2`` (strictly); a row with
    fewer hits is padded with its first hit, and a row without any with ``0`` (``count`` 0
    tells those apart). ``count[j] = min(k, hits)``.
    """
    return ball_query_radii(points, centres, (radius,), k)[0]


def ball_query_radii(points: torch.Tensor, centres: torch.Tensor, radii: tuple[float, ...] | list[float],
                     k: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """:func:`ball_query` for several radii at once (a multi-scale grouping level), one
    ``(idx, count)`` per radius.

    The points are scanned in index order, ``_BLOCK`` at a time, and a centre drops out once
    it has ``k`` hits at every radius: in a cloud in random order (as the network's input
    is) the first ``k`` hits of a dense neighbourhood come early, so most of the distance
    matrix is never computed. The result is that of a scan of every point.
    """
    _check_points("points", points)
    _check_points("centres", centres)
    radii = [float(r) for r in radii]
    if not radii or not all(r > 0 for r in radii):
        raise ValueError(f"ball_query: radii must be positive, got {radii}")
    if k < 1:
        raise ValueError(f"ball_query: k must be >= 1, got {k}")
    M, N, dev = centres.shape[0], points.shape[0], points.device
    found = [torch.zeros((M, k), dtype=torch.int64, device=dev) for _ in radii]
    filled = [torch.zeros(M, dtype=torch.int64, device=dev) for _ in radii]
    r2 = [r * r for r in radii]
    active = torch.arange(M, device=dev)
    for s in range(0, N, _BLOCK):
        if len(active) == 0:
            break
        d2 = _squared_distances(centres[active], points[s:s + _BLOCK])
        for j in range(len(radii)):
            todo = torch.nonzero(filled[j][active] < k).squeeze(1)  # rows still short at this radius
            if len(todo) == 0:
                continue
            rows_j = active[todo]
            hit = (d2 if len(todo) == len(active) else d2[todo]) < r2[j]
            rank = hit.cumsum(dim=1) + filled[j][rows_j][:, None]  # 1-based rank among all hits so far
            rows, cols = torch.nonzero(hit & (rank <= k), as_tuple=True)
            found[j][rows_j[rows], rank[rows, cols] - 1] = cols + s
            filled[j][rows_j] = rank[:, -1].clamp(max=k)
        done = torch.stack([f[active] >= k for f in filled]).all(dim=0)
        active = active[~done]
    slot = torch.arange(k, device=dev)[None, :]
    # pad each short row with its first hit (0 when it has none)
    return [(torch.where(slot < f[:, None], idx, idx[:, :1]), f) for idx, f in zip(found, filled, strict=True)]


def knn(known: torch.Tensor, queries: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` nearest of ``known`` ``(M, 3)`` to each of ``queries`` ``(Q, 3)``:
    ``(idx (Q, k) int64, squared distance (Q, k))``, nearest first (ties: lowest index)."""
    _check_points("known", known)
    _check_points("queries", queries)
    M = known.shape[0]
    if not 1 <= k <= M:
        raise ValueError(f"knn: k must be in [1, {M}] for {M} known points, got {k}")
    idx, dist = [], []
    for s in range(0, queries.shape[0], _CHUNK):
        q = queries[s:s + _CHUNK]
        d2 = _squared_distances(q, known)
        d, i = torch.sort(d2, dim=1, stable=True)  # stable: ties by index
        idx.append(i[:, :k])
        dist.append(d[:, :k].to(known.dtype))
    if not idx:
        return (torch.zeros((0, k), dtype=torch.int64, device=known.device),
                torch.zeros((0, k), dtype=known.dtype, device=known.device))
    return torch.cat(idx), torch.cat(dist)


def knn_interpolate(features: torch.Tensor, known: torch.Tensor, queries: torch.Tensor, k: int = 3,
                    eps: float = 1e-16) -> torch.Tensor:
    """Features ``(Q, C)`` at ``queries`` ``(Q, 3)``: the mean of the features ``(M, C)`` of
    the ``k`` nearest ``known`` points ``(M, 3)`` weighted by ``1 / max(d^2, eps)``.

    A query that coincides with a known point gets (to about ``eps`` relative) that point's
    features, as torch-geometric's ``knn_interpolate``, whose clamp this copies.
    """
    if features.ndim != 2 or features.shape[0] != known.shape[0]:
        raise ValueError(f"knn_interpolate: features must be (M, C) with M = {known.shape[0]} known points, "
                         f"got {tuple(features.shape)}")
    idx, d2 = knn(known, queries, k)
    w = 1.0 / torch.clamp(d2, min=eps)
    w = w / w.sum(dim=1, keepdim=True)
    return (features[idx] * w[..., None].to(features.dtype)).sum(dim=1)
