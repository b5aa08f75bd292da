"""From an RGB-D image to the network's inputs: resized image, xyz map, sampled cloud.

The data module (training) and ``posenet.Predictor`` (inference) both call
:func:`prepare_inputs`, so that what the network sees at test time is exactly what it saw
in training. All geometry is in the OpenCV camera frame, metres.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import cv2
import numpy as np

from data.conventions import backproject
from data.nocs_format import check_depth, check_intrinsics


@dataclass(frozen=True)
class InputConfig:
    """What the network receives.

    ``image_size`` (width, height) the RGB-D image is resized to (640x480 = no resize);
    ``n_points`` sampled from the valid depth pixels (FFB6D: 12800 = 480*640/24);
    depths outside ``[min_depth, max_depth]`` metres count as invalid.

    ``foreground_fraction`` of the points are drawn from the pixels more than
    ``plane_margin`` metres above the dominant plane of the depth (the table, found by
    RANSAC; "above" = on the camera's side), the rest uniformly from every valid pixel.
    0 is FFB6D's uniform sampling. On a tabletop most of the image is table, so uniform
    sampling leaves a few dozen points on a small object seen from above.
    """

    image_size: tuple[int, int] = (640, 480)
    n_points: int = 12800
    min_depth: float = 0.05
    max_depth: float = 3.0
    foreground_fraction: float = 0.0
    plane_margin: float = 0.01

    def __post_init__(self) -> None:
        w, h = self.image_size
        if w < 8 or h < 8:
            raise ValueError(f"InputConfig: image_size must be at least 8x8, got {self.image_size}")
        if self.n_points < 4:
            raise ValueError(f"InputConfig: n_points must be >= 4, got {self.n_points}")
        if not 0 <= self.min_depth < self.max_depth:
            raise ValueError(f"InputConfig: need 0 <= min_depth < max_depth, got {self.min_depth}, {self.max_depth}")
        if not 0.0 <= self.foreground_fraction <= 1.0:
            raise ValueError(f"InputConfig: foreground_fraction must be in [0, 1], got {self.foreground_fraction}")
        if not self.plane_margin >= 0.0:
            raise ValueError(f"InputConfig: plane_margin must be >= 0 metres, got {self.plane_margin}")

    def to_dict(self) -> dict[str, Any]:
        """Plain form (lists, ints, floats) for checkpoints and bundles; :meth:`from_dict` reads it."""
        return {"image_size": [int(v) for v in self.image_size], "n_points": int(self.n_points),
                "min_depth": float(self.min_depth), "max_depth": float(self.max_depth),
                "foreground_fraction": float(self.foreground_fraction), "plane_margin": float(self.plane_margin)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> InputConfig:
        """Inverse of :meth:`to_dict` (absent keys take the defaults: bundles written before a
        field existed); ``ValueError`` naming unknown keys."""
        unknown = sorted(set(d) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"input config: unknown keys {unknown}")
        kw = dict(d)
        if "image_size" in kw:
            kw["image_size"] = tuple(int(v) for v in kw["image_size"])
        return cls(**kw)


def resize_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics after scaling an image by (sx, sy), pixel centres kept consistent."""
    K2 = np.asarray(K, dtype=np.float64).copy()
    K2[0, 0] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K2


def resize_rgbd(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, size: tuple[int, int],
                masks: tuple[np.ndarray, ...] = ()) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """Resize to ``size`` (w, h): RGB by area averaging, depth and label maps by nearest
    neighbour (mixing depths across an edge would invent points in mid-air)."""
    h0, w0 = depth.shape
    w, h = size
    if (w, h) == (w0, h0):
        return rgb, depth, np.asarray(K, dtype=np.float64), masks
    interp = cv2.INTER_AREA if w < w0 else cv2.INTER_LINEAR
    rgb2 = cv2.resize(rgb, (w, h), interpolation=interp)
    depth2 = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
    masks2 = tuple(cv2.resize(m, (w, h), interpolation=cv2.INTER_NEAREST) for m in masks)
    return rgb2, depth2, resize_intrinsics(K, w / w0, h / h0), masks2


def normals_from_xyz(xyz: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(H, W, 3) unit normals from an organised point map by central differences.

    Normals point toward the camera (``n . p < 0``); where a neighbour is invalid the
    one-sided difference is used, and where neither exists the viewing ray is used.
    """
    p = xyz.astype(np.float32)
    v = valid
    pad_p = np.pad(p, ((1, 1), (1, 1), (0, 0)), mode="edge")
    pad_v = np.pad(v, 1, mode="constant", constant_values=False)
    right, left = pad_p[1:-1, 2:], pad_p[1:-1, :-2]
    down, up = pad_p[2:, 1:-1], pad_p[:-2, 1:-1]
    vr, vl, vd, vu = pad_v[1:-1, 2:], pad_v[1:-1, :-2], pad_v[2:, 1:-1], pad_v[:-2, 1:-1]
    du = np.where(vr[..., None], right, p) - np.where(vl[..., None], left, p)
    dv = np.where(vd[..., None], down, p) - np.where(vu[..., None], up, p)
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    ray = p / np.maximum(np.linalg.norm(p, axis=-1, keepdims=True), 1e-9)
    ok = (norm[..., 0] > 1e-12) & v
    n = np.where(ok[..., None], n / np.maximum(norm, 1e-12), -ray)
    flip = np.sum(n * p, axis=-1) > 0
    n[flip] *= -1
    return n.astype(np.float32)


def sample_pixels(valid: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,) flat indices of valid pixels in random order (with repetition when too few).

    The order is random, so taking the first ``n / 4**i`` points is the random
    sub-sampling RandLA-Net needs at each layer.
    """
    idx = np.flatnonzero(valid.ravel())
    if idx.size == 0:
        raise ValueError("no valid depth pixel to sample points from (empty depth)")
    if idx.size >= n:
        return rng.choice(idx, size=n, replace=False)
    reps = rng.permutation(np.resize(rng.permutation(idx), n))
    return reps


def fit_dominant_plane(points: np.ndarray, rng: np.random.Generator, iterations: int = 64,
                       inlier_distance: float = 0.008, max_points: int = 2000) -> tuple[np.ndarray, float] | None:
    """RANSAC plane ``n . p + d = 0`` through the most points of ``points`` (M, 3) metres.

    Fits on at most ``max_points`` random points, refines on the inliers by least squares
    and orients ``n`` toward the camera (the origin: ``d > 0``). None when fewer than 3
    points or no plane holds 3 inliers.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 3:
        return None
    if len(pts) > max_points:
        pts = pts[rng.choice(len(pts), size=max_points, replace=False)]
    triples = rng.integers(0, len(pts), size=(iterations, 3))
    a, b, c = pts[triples[:, 0]], pts[triples[:, 1]], pts[triples[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-9
    if not ok.any():
        return None
    normals, a = normals[ok] / norms[ok, None], a[ok]
    dist = np.abs(pts @ normals.T - np.sum(normals * a, axis=1))  # (M, hypotheses)
    counts = (dist < inlier_distance).sum(0)
    best = int(np.argmax(counts))
    if counts[best] < 3:
        return None
    inliers = pts[dist[:, best] < inlier_distance]
    centre = inliers.mean(0)
    n = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]
    d = -float(n @ centre)
    if d < 0:
        n, d = -n, -d
    return n, d


def above_plane(xyz: np.ndarray, valid: np.ndarray, margin: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) bool: valid pixels more than ``margin`` metres above the dominant plane
    (toward the camera); every valid pixel when no plane is found."""
    pts = xyz[valid]
    plane = fit_dominant_plane(pts, rng)
    if plane is None:
        return valid.copy()
    n, d = plane
    out = np.zeros_like(valid)
    out[valid] = pts @ n + d > margin
    return out


def sample_pixels_focused(valid: np.ndarray, foreground: np.ndarray, n: int, fraction: float,
                          rng: np.random.Generator) -> np.ndarray:
    """(n,) flat pixel indices: ``round(fraction * n)`` from ``foreground`` (all of them,
    repeated, when there are fewer), the rest uniformly from ``valid``; random order."""
    fg_idx = np.flatnonzero(foreground.ravel())
    n_fg = min(int(round(fraction * n)), n)
    if fg_idx.size == 0 or n_fg == 0:
        return sample_pixels(valid, n, rng)
    if fg_idx.size >= n_fg:
        fg = rng.choice(fg_idx, size=n_fg, replace=False)
    else:
        fg = np.resize(rng.permutation(fg_idx), n_fg)
    rest = sample_pixels(valid, n - n_fg, rng) if n > n_fg else np.zeros(0, dtype=np.int64)
    return rng.permutation(np.concatenate([fg, rest]))


def no_valid_depth_message(depth: np.ndarray, cfg: InputConfig) -> str:
    """Why no depth pixel lies in ``[min_depth, max_depth]``: an empty depth, or one that
    looks like millimetres (median above 20) given where metres are expected."""
    seen = depth[depth > 0]
    text = f"no valid depth pixel to sample points from (none in [{cfg.min_depth:g}, {cfg.max_depth:g}] m"
    if seen.size == 0:
        return text + "; the depth is all zero)"
    median = float(np.median(seen))
    text += f"; median depth {median:g})"
    if median > 20:
        text += ": is the depth in millimetres? It must be in metres (a 16-bit PNG's millimetres / 1000)"
    return text


def prepare_inputs(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, cfg: InputConfig,
                   rng: np.random.Generator, label_maps: tuple[np.ndarray, ...] = ()) -> dict[str, np.ndarray]:
    """Network inputs of one RGB-D frame.

    ``rgb`` uint8 (H0, W0, 3) RGB, ``depth`` float32 (H0, W0) metres (0 invalid),
    ``K`` (3, 3). ``label_maps`` (e.g. the instance mask) are resized with the image and
    returned sampled at the points as ``label_maps`` (list of (N,) arrays).

    Returns ``rgb`` float32 (3, H, W) in [0, 1], ``xyz_map`` float32 (3, H, W), ``cloud``
    float32 (N, 9) = xyz, rgb, normal; ``choose`` int64 (N,) flat pixel indices;
    ``intrinsics`` float32 (3, 3) of the resized image; ``valid`` bool (H, W).
    """
    rgb = np.asarray(rgb)
    depth = np.asarray(depth, dtype=np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
    if depth.ndim != 2 or depth.shape != rgb.shape[:2]:
        raise ValueError(f"depth must be (H, W) matching rgb {rgb.shape[:2]}, got {depth.shape}")
    K = check_intrinsics(K)
    depth = check_depth(depth)
    rgb, depth, K, label_maps = resize_rgbd(rgb, depth, K, cfg.image_size, label_maps)
    valid = (depth >= cfg.min_depth) & (depth <= cfg.max_depth)
    if not valid.any():
        raise ValueError(no_valid_depth_message(depth, cfg))
    xyz = backproject(np.where(valid, depth, 0), K)
    normals = normals_from_xyz(xyz, valid)
    if cfg.foreground_fraction > 0:
        foreground = above_plane(xyz, valid, cfg.plane_margin, rng)
        choose = sample_pixels_focused(valid, foreground, cfg.n_points, cfg.foreground_fraction, rng)
    else:
        choose = sample_pixels(valid, cfg.n_points, rng)
    rgb_f = rgb.astype(np.float32) / 255.0
    flat_xyz = xyz.reshape(-1, 3)[choose]
    cloud = np.concatenate([flat_xyz, rgb_f.reshape(-1, 3)[choose], normals.reshape(-1, 3)[choose]], axis=1)
    out = {
        "rgb": np.ascontiguousarray(rgb_f.transpose(2, 0, 1)),
        "xyz_map": np.ascontiguousarray(xyz.transpose(2, 0, 1)),
        "cloud": cloud.astype(np.float32),
        "choose": choose.astype(np.int64),
        "intrinsics": K.astype(np.float32),
        "valid": valid,
    }
    if label_maps:
        out["label_maps"] = [m.reshape(-1)[choose] for m in label_maps]  # type: ignore[assignment]
    return out
