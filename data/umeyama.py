"""Least-squares similarity transforms between corresponding 3D point sets (Umeyama 1991).

``dst ~= s * R @ src + t`` with ``R`` a proper rotation (det +1), ``s > 0`` and ``t`` a
translation, minimising the (optionally weighted) sum of squared residuals. The core is
batched torch (it runs on whatever device its inputs live on); :func:`umeyama` takes and
returns numpy arrays or torch tensors alike. :func:`umeyama_ransac` is the NOCS-style robust
wrapper the data loader uses to recover 9-DoF poses from NOCS coordinate maps and depth.

The reflection fix: when ``det(U) det(V) < 0`` the SVD's best orthogonal matrix is a
reflection, so the last singular direction is flipped (``S = diag(1, 1, -1)``), which gives
the best *proper* rotation, and the scale uses ``tr(D S)``.

Degenerate input -- fewer than three distinct points, collinear points, or a target that
collapses to a point -- leaves the rotation undetermined. It is detected through the rank of
the cross-covariance (second singular value relative to the first): the single-problem
functions raise ``ValueError``; the batched one reports it in ``valid``.

Nothing here imports the rest of the project beyond numpy and torch.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch

Array = Any  # np.ndarray or torch.Tensor


class Similarity(NamedTuple):
    """``dst = s * R @ src + t``: ``R`` (..., 3, 3) proper rotation, ``t`` (..., 3), ``s`` (...,)."""

    R: Array
    t: Array
    s: Array

    def matrix(self) -> Array:
        """(..., 4, 4) ``[[s R, t], [0, 1]]`` (the NOCS ``sRT`` form), same array type as ``R``."""
        if isinstance(self.R, torch.Tensor):
            out = torch.zeros(self.R.shape[:-2] + (4, 4), dtype=self.R.dtype, device=self.R.device)
            out[..., :3, :3] = self.R * torch.as_tensor(self.s, dtype=self.R.dtype)[..., None, None]
            out[..., :3, 3] = self.t
            out[..., 3, 3] = 1.0
            return out
        R = np.asarray(self.R)
        out = np.zeros(R.shape[:-2] + (4, 4), dtype=R.dtype)
        out[..., :3, :3] = R * np.asarray(self.s)[..., None, None]
        out[..., :3, 3] = self.t
        out[..., 3, 3] = 1.0
        return out

    def apply(self, points: Array) -> Array:
        """``s R p + t`` for points (..., N, 3)."""
        if isinstance(self.R, torch.Tensor):
            s = torch.as_tensor(self.s, dtype=self.R.dtype)
            return s[..., None, None] * points @ self.R.transpose(-1, -2) + self.t[..., None, :]
        R = np.asarray(self.R)
        return np.asarray(self.s)[..., None, None] * np.asarray(points) @ np.swapaxes(R, -1, -2) + np.asarray(
            self.t
        )[..., None, :]


class BatchedUmeyama(NamedTuple):
    """Result of :func:`umeyama_batched`: the fit, its weighted RMS residual (B,) in ``dst``
    units, and ``valid`` (B,) False where the problem was degenerate (the fit there is
    identity / zero / one, never NaN)."""

    transform: Similarity
    residual: torch.Tensor
    valid: torch.Tensor


class RansacResult(NamedTuple):
    """Result of :func:`umeyama_ransac`: the transform refitted on the inliers, the inlier
    mask (N,), the RMS residual over the inliers and the inlier threshold used (dst units)."""

    transform: Similarity
    inliers: Array
    residual: float
    threshold: float


def _default_rank_tol(dtype: torch.dtype) -> float:
    # The second singular value of the cross-covariance scales with the spread of the
    # weakest of the two leading directions; below this fraction of the first one the
    # rotation about the dominant axis is numerically undetermined.
    return 1e-7 if dtype == torch.float64 else 1e-4


def umeyama_batched(
    src: torch.Tensor,
    dst: torch.Tensor,
    weights: torch.Tensor | None = None,
    with_scale: bool = True,
    rank_tol: float | None = None,
) -> BatchedUmeyama:
    """Batched weighted Umeyama fit of ``dst ~= s R src + t``.

    Args:
        src, dst: (B, N, 3) corresponding points (any unit; ``t`` and the residual are in
            ``dst`` units).
        weights: optional (B, N) non-negative weights (zero drops a point; they need not sum
            to one). Use it also to pad problems of different sizes.
        with_scale: fit ``s`` (similarity) or fix ``s = 1`` (rigid).
        rank_tol: a problem is degenerate when the second singular value of the
            cross-covariance is below ``rank_tol`` times the first (collinear or coincident
            points); default 1e-7 in float64, 1e-4 otherwise.

    Returns:
        :class:`BatchedUmeyama`; degenerate problems (also: fewer than 3 points with
        positive weight, non-finite input) have ``valid`` False and an identity transform.
    """
    if src.ndim != 3 or src.shape[-1] != 3 or dst.shape != src.shape:
        raise ValueError(
            f"umeyama_batched: src and dst must both be (B, N, 3); got {tuple(src.shape)} and {tuple(dst.shape)}"
        )
    B, N, _ = src.shape
    dtype = src.dtype if src.dtype.is_floating_point else torch.float32
    src = src.to(dtype)
    dst = dst.to(dtype)
    if weights is None:
        w = torch.ones(B, N, dtype=dtype, device=src.device)
    else:
        if weights.shape != (B, N):
            raise ValueError(f"umeyama_batched: weights must be (B, N) = {(B, N)}, got {tuple(weights.shape)}")
        w = weights.to(dtype)
    finite = torch.isfinite(src).all(-1) & torch.isfinite(dst).all(-1) & torch.isfinite(w)
    if bool((w[finite] < 0).any()):
        raise ValueError("umeyama_batched: weights must be non-negative")
    # A non-finite point (or weight) only spoils its problem when it carries weight.
    spoiled = (~finite & (w != 0)).any(-1)
    w = torch.where(finite, w, torch.zeros((), dtype=dtype, device=src.device))
    enough = ((w > 0).sum(-1) >= 3) & ~spoiled
    src = torch.where(finite[..., None], src, torch.zeros((), dtype=dtype, device=src.device))
    dst = torch.where(finite[..., None], dst, torch.zeros((), dtype=dtype, device=src.device))

    w_sum = w.sum(-1, keepdim=True).clamp_min(torch.finfo(dtype).tiny)
    wn = w / w_sum  # (B, N), sums to 1 where any weight is positive
    mu_src = (wn[..., None] * src).sum(1)  # (B, 3)
    mu_dst = (wn[..., None] * dst).sum(1)
    xs = src - mu_src[:, None]
    ys = dst - mu_dst[:, None]
    var_src = (wn * (xs * xs).sum(-1)).sum(-1)  # (B,)
    cov = torch.einsum("bn,bni,bnj->bij", wn, ys, xs)  # (B, 3, 3): E[(y - mu_y)(x - mu_x)^T]

    U, D, Vh = torch.linalg.svd(cov)
    flip = torch.linalg.det(U) * torch.linalg.det(Vh) < 0
    S = torch.ones(B, 3, dtype=dtype, device=src.device)
    S[:, 2] = torch.where(flip, -1.0, 1.0).to(dtype)
    R = U @ torch.diag_embed(S) @ Vh
    tol = _default_rank_tol(dtype) if rank_tol is None else rank_tol
    rank_ok = (D[:, 0] > 0) & (D[:, 1] > tol * D[:, 0]) & (var_src > 0)
    if with_scale:
        s = (D * S).sum(-1) / var_src.clamp_min(torch.finfo(dtype).tiny)
        rank_ok = rank_ok & (s > 0)
    else:
        s = torch.ones(B, dtype=dtype, device=src.device)
    valid = enough & rank_ok & torch.isfinite(s) & torch.isfinite(R).all(-1).all(-1)

    eye = torch.eye(3, dtype=dtype, device=src.device).expand(B, 3, 3)
    R = torch.where(valid[:, None, None], R, eye)
    s = torch.where(valid, s, torch.ones((), dtype=dtype, device=src.device))
    t = mu_dst - s[:, None] * (R @ mu_src[..., None])[..., 0]
    t = torch.where(valid[:, None], t, torch.zeros((), dtype=dtype, device=src.device))
    pred = s[:, None, None] * src @ R.transpose(1, 2) + t[:, None]
    residual = torch.sqrt((wn * ((pred - dst) ** 2).sum(-1)).sum(-1))
    return BatchedUmeyama(Similarity(R, t, s), residual, valid)


def _as_tensor(x: Array, name: str) -> tuple[torch.Tensor, bool]:
    """(tensor, was_numpy); float64 for numpy input so that exactness tests hold."""
    if isinstance(x, torch.Tensor):
        return x, False
    arr = np.asarray(x)
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{name} must be numeric, got dtype {arr.dtype}")
    return torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float64)), True


def _check_points(src: torch.Tensor, dst: torch.Tensor, fn: str) -> None:
    if src.ndim != 2 or src.shape[-1] != 3:
        raise ValueError(f"{fn}: src must be (N, 3), got {tuple(src.shape)}")
    if dst.shape != src.shape:
        raise ValueError(f"{fn}: dst must match src {tuple(src.shape)}, got {tuple(dst.shape)}")
    if not (torch.isfinite(src).all() and torch.isfinite(dst).all()):
        raise ValueError(f"{fn}: src/dst contain NaN or inf")


def umeyama(
    src: Array,
    dst: Array,
    weights: Array | None = None,
    with_scale: bool = True,
    rank_tol: float | None = None,
) -> tuple[Similarity, float]:
    """Weighted Umeyama fit of ``dst ~= s R src + t`` for one problem.

    ``src``, ``dst``: (N, 3) numpy arrays or torch tensors; ``weights`` optional (N,).
    Returns ``(Similarity, rms_residual)`` in the input's array type (numpy input gives
    float64 numpy; ``s`` a float for numpy). Raises ``ValueError`` on degenerate input
    (fewer than 3 points with positive weight, collinear or coincident points, NaN).
    """
    src_t, was_np = _as_tensor(src, "src")
    dst_t, _ = _as_tensor(dst, "dst")
    dst_t = dst_t.to(src_t.dtype if src_t.dtype.is_floating_point else torch.float64)
    _check_points(src_t, dst_t, "umeyama")
    w_t = None
    if weights is not None:
        w_t, _ = _as_tensor(weights, "weights")
        if w_t.shape != (src_t.shape[0],):
            raise ValueError(f"umeyama: weights must be ({src_t.shape[0]},), got {tuple(w_t.shape)}")
        if not bool(torch.isfinite(w_t).all()) or bool((w_t < 0).any()):
            raise ValueError("umeyama: weights must be finite and non-negative")
        w_t = w_t[None]
    n_pos = int((w_t[0] > 0).sum()) if w_t is not None else src_t.shape[0]
    if n_pos < 3:
        raise ValueError(f"umeyama: need at least 3 points (with positive weight), got {n_pos}")
    fit = umeyama_batched(src_t[None], dst_t[None], w_t, with_scale=with_scale, rank_tol=rank_tol)
    if not bool(fit.valid[0]):
        raise ValueError(
            "umeyama: degenerate correspondences (fewer than 3 distinct points, collinear points "
            "or a target collapsed to a point): the rotation is undetermined"
        )
    R, t, s = fit.transform.R[0], fit.transform.t[0], fit.transform.s[0]
    if was_np:
        return Similarity(R.numpy(), t.numpy(), float(s)), float(fit.residual[0])
    return Similarity(R, t, s), float(fit.residual[0])


def umeyama_ransac(
    src: Array,
    dst: Array,
    n_iterations: int = 128,
    sample_size: int = 5,
    inlier_ratio: float = 0.1,
    refine_iterations: int = 3,
    generator: np.random.Generator | int | None = 0,
    with_scale: bool = True,
) -> RansacResult:
    """Robust similarity fit, NOCS style: ``n_iterations`` random ``sample_size``-point
    Umeyama fits (all at once, batched), the one with most inliers wins, then it is refitted
    on its inliers (``refine_iterations`` times, or until the inlier set stops changing).

    A correspondence is an inlier when ``|s R src + t - dst| < inlier_ratio * diameter * s``,
    ``diameter`` being twice the largest distance of ``src`` from its centroid (so the
    threshold is a fixed fraction of the object size, carried to the target's scale by the
    candidate ``s``; NOCS successors use 0.1). ``src`` is typically NOCS coordinates (N, 3)
    and ``dst`` the back-projected depth points in metres.

    ``generator`` (numpy Generator or seed) makes the samples deterministic. Returns a
    :class:`RansacResult` in the input's array type; raises ``ValueError`` when fewer than
    ``sample_size`` points are given or no sample yields a non-degenerate model.
    """
    src_t, was_np = _as_tensor(src, "src")
    dst_t, _ = _as_tensor(dst, "dst")
    dtype = src_t.dtype if src_t.dtype.is_floating_point else torch.float64
    src_t, dst_t = src_t.to(dtype), dst_t.to(dtype)
    _check_points(src_t, dst_t, "umeyama_ransac")
    if sample_size < 3:
        raise ValueError(f"umeyama_ransac: sample_size must be >= 3, got {sample_size}")
    if n_iterations < 1:
        raise ValueError(f"umeyama_ransac: n_iterations must be >= 1, got {n_iterations}")
    if not inlier_ratio > 0:
        raise ValueError(f"umeyama_ransac: inlier_ratio must be > 0, got {inlier_ratio}")
    N = src_t.shape[0]
    if N < sample_size:
        raise ValueError(f"umeyama_ransac: need at least sample_size={sample_size} points, got {N}")
    rng = generator if isinstance(generator, np.random.Generator) else np.random.default_rng(generator)
    # Samples without replacement within each iteration: duplicates would waste the sample.
    keys = rng.random((n_iterations, N))
    idx = np.argpartition(keys, sample_size - 1, axis=1)[:, :sample_size] if N > sample_size else np.tile(
        np.arange(N), (n_iterations, 1)
    )
    idx_t = torch.from_numpy(idx).to(src_t.device)
    fits = umeyama_batched(src_t[idx_t], dst_t[idx_t], with_scale=with_scale)
    if not bool(fits.valid.any()):
        raise ValueError("umeyama_ransac: every sample was degenerate (collinear or coincident points)")

    centred = src_t - src_t.mean(0)
    diameter = 2.0 * float(torch.linalg.norm(centred, dim=-1).max())
    if diameter <= 0:
        raise ValueError("umeyama_ransac: src collapses to a single point")

    def inliers_of(tr: Similarity, batched: bool) -> tuple[torch.Tensor, torch.Tensor]:
        R, t, s = tr
        if not batched:
            R, t, s = R[None], t[None], torch.as_tensor(s, dtype=dtype)[None]
        pred = s[:, None, None] * src_t[None] @ R.transpose(1, 2) + t[:, None]
        err = torch.linalg.norm(pred - dst_t[None], dim=-1)  # (I, N)
        thr = inlier_ratio * diameter * s  # (I,)
        return err < thr[:, None], thr

    mask, _ = inliers_of(fits.transform, batched=True)
    counts = torch.where(fits.valid, mask.sum(-1), torch.full_like(fits.valid, -1, dtype=torch.long))
    best = int(torch.argmax(counts))
    inl = mask[best]
    transform = Similarity(fits.transform.R[best], fits.transform.t[best], fits.transform.s[best])
    thr = inlier_ratio * diameter * float(transform.s)
    for _ in range(refine_iterations):
        if int(inl.sum()) < 3:
            break
        refit = umeyama_batched(src_t[inl][None], dst_t[inl][None], with_scale=with_scale)
        if not bool(refit.valid[0]):
            break
        transform = Similarity(refit.transform.R[0], refit.transform.t[0], refit.transform.s[0])
        new_inl, thr_t = inliers_of(transform, batched=False)
        new_inl, thr = new_inl[0], float(thr_t[0])
        if bool((new_inl == inl).all()):
            break
        inl = new_inl
    if int(inl.sum()) < 3:
        raise ValueError(f"umeyama_ransac: best model has only {int(inl.sum())} inliers")
    R, t, s = transform
    pred = float(s) * src_t[inl] @ R.T + t
    residual = float(torch.sqrt(((pred - dst_t[inl]) ** 2).sum(-1).mean()))
    if was_np:
        return RansacResult(Similarity(R.numpy(), t.numpy(), float(s)), inl.numpy(), residual, thr)
    return RansacResult(Similarity(R, t, s), inl, residual, thr)
