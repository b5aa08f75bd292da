"""Batched SimKinect in torch, for on-the-fly augmentation on the training device.

Same model and arithmetic as :mod:`data.simkinect.fast`: on identical pre-drawn shifts
and noise, :func:`kinect_noise_from_draws_torch` returns the numpy result bit for bit
(checked on CPU by the tests). ``cv2.remap`` is emulated exactly: coordinates rounded to
1/32 px (half to even), float32 bilinear weights (exact products of multiples of 1/32),
float64 accumulation in OpenCV's order, outside neighbours 0. Work is in float64, as the
numpy path; the random draws are torch's (``torch.randn``), not numpy's.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import torch
from torch import Tensor

from data.simkinect.params import MAX_SIDE, KinectNoiseParams, resolve_params
from data.simkinect.pattern import dot_pattern
from data.simkinect.plan import filter_plan

_TAB = 32
"""cv2.remap's sub-pixel resolution (INTER_TAB_SIZE)."""


def add_kinect_noise_torch(
    depth: Tensor,
    generator: torch.Generator | None = None,
    params: KinectNoiseParams | None = None,
    **overrides: Any,
) -> Tensor:
    """Kinect-like noise on a batch ``depth`` (B, H, W) float metres (0 = invalid).

    Returns (B, H, W) float32 on ``depth``'s device. Draws ``randn(B, H, W, 2)`` shifts
    (x, y) then ``randn(B, H, W)`` from ``generator`` (on that device) or torch's default.
    NaN, inf and negative depths count as invalid.
    """
    p = resolve_params(params, overrides)
    clean = checked_depth_torch(depth)
    b, h, w = clean.shape
    shifts = torch.randn((b, h, w, 2), generator=generator, device=clean.device, dtype=torch.float64)
    shifts = (shifts * p.shift_std).to(torch.float32)
    noise = torch.randn((b, h, w), generator=generator, device=clean.device, dtype=torch.float64)
    return kinect_noise_from_draws_torch(clean, shifts, noise, p)


def checked_depth_torch(depth: Any) -> Tensor:
    """float64 copy of a (B, H, W) float tensor with NaN, inf and negatives set to 0."""
    if not isinstance(depth, Tensor):
        raise ValueError(f"depth must be a torch.Tensor of shape (B, H, W), got {type(depth).__name__}")
    if depth.ndim != 3:
        raise ValueError(f"depth must be a (B, H, W) batch of depth images, got shape {tuple(depth.shape)}")
    if not depth.is_floating_point():
        raise ValueError(f"depth must be floating-point metres, got dtype {depth.dtype}")
    b, h, w = depth.shape
    if b == 0 or h == 0 or w == 0 or h > MAX_SIDE or w > MAX_SIDE:
        raise ValueError(
            f"depth must be a non-empty batch of at most {MAX_SIDE}x{MAX_SIDE} images, got {tuple(depth.shape)}"
        )
    d = depth.to(torch.float64)
    return torch.where(torch.isfinite(d) & (d >= 0), d, torch.zeros((), dtype=d.dtype, device=d.device))


def remap_bilinear_like_cv2(depth: Tensor, shifts: Tensor) -> Tensor:
    """Step 1: (B, H, W) float64 depth sampled at pixel + shift as ``cv2.remap`` does."""
    b, h, w = depth.shape
    dev = depth.device
    gx = torch.arange(w, device=dev, dtype=torch.float32).view(1, 1, w)
    gy = torch.arange(h, device=dev, dtype=torch.float32).view(1, h, 1)
    x = torch.clamp(gx + shifts[..., 0], min=0.0, max=float(w))
    y = torch.clamp(gy + shifts[..., 1], min=0.0, max=float(h))
    xi = torch.round(x * _TAB).to(torch.int64)  # x * 32 is exact in float32
    yi = torch.round(y * _TAB).to(torch.int64)
    ax = (xi & (_TAB - 1)).to(torch.float32) * (1.0 / _TAB)
    ay = (yi & (_TAB - 1)).to(torch.float32) * (1.0 / _TAB)
    x0, y0 = xi >> 5, yi >> 5  # in [0, W] and [0, H]
    w00 = ((1 - ay) * (1 - ax)).to(torch.float64)
    w01 = ((1 - ay) * ax).to(torch.float64)
    w10 = (ay * (1 - ax)).to(torch.float64)
    w11 = (ay * ax).to(torch.float64)
    # Two rows / columns of zeros stand for everything outside the image.
    padded = torch.nn.functional.pad(depth, (0, 2, 0, 2)).reshape(b, -1)
    stride = w + 2
    base = y0 * stride + x0

    def at(offset: int) -> Tensor:
        return torch.gather(padded, 1, (base + offset).reshape(b, -1)).reshape(b, h, w)

    return ((at(0) * w00 + at(1) * w01) + at(stride) * w10) + at(stride + 1) * w11


@functools.lru_cache(maxsize=8)
def _plan_tensors(h: int, w: int, window: int, weight_scale: float, fill_radius_sq: int, device: str) -> dict:
    plan = filter_plan(h, w, window, weight_scale, fill_radius_sq)
    dev = torch.device(device)
    t = {}
    for name in (
        "centre",
        "corners",
        "dot_index",
        "dot_window",
        "dot_mass",
        "dot_weight",
        "total_mass",
        "fill",
    ):
        array = getattr(plan, name)
        wide = np.int64 if np.issubdtype(array.dtype, np.integer) else np.float64  # index with int64
        t[name] = torch.from_numpy(array.astype(wide)).to(dev)
    t["pattern"] = torch.from_numpy(dot_pattern(h, w).astype("int64")).to(dev)
    t["n_windows"] = plan.n_windows
    return t


def _window_sums(values: Tensor, corners: Tensor) -> Tensor:
    """(B, K) exact int64 sums of (B, H, W) int64 ``values`` over the plan's windows."""
    b = values.shape[0]
    integral = torch.nn.functional.pad(values.cumsum(1).cumsum(2), (1, 0, 1, 0)).reshape(b, -1)
    return (
        integral[:, corners[0]] - integral[:, corners[1]] - integral[:, corners[2]] + integral[:, corners[3]]
    )


def kinect_noise_from_draws_torch(
    depth: Tensor, shifts: Tensor, noise: Tensor, p: KinectNoiseParams
) -> Tensor:
    """The model on pre-drawn noise: ``depth`` (B, H, W) float64 m, already checked;
    ``shifts`` (B, H, W, 2) float32 px (x, y); ``noise`` (B, H, W) float64 standard normal."""
    b, h, w = depth.shape
    dev = depth.device
    t = _plan_tensors(h, w, p.window, float(p.weight_scale), p.fill_radius_sq, str(dev))
    n_win = t["n_windows"]
    steps = float(p.disparity_steps)
    inv8 = p.invalid_disparity * steps

    # 2. disp8 = round(fb * steps / (d + eps)), as in the numpy path.
    shifted = remap_bilinear_like_cv2(depth, shifts)
    disp8 = torch.round((p.focal_baseline * steps) / (shifted + p.depth_epsilon))
    valid = (disp8 < inv8) & (shifted > 0)

    # 3. Window tests (all windows at once; acceptance never depends on the fill).
    flat_valid = valid.reshape(b, -1)
    accepted = torch.zeros((b, n_win), dtype=torch.bool, device=dev)
    centre_disp8 = disp8.reshape(b, -1)[:, t["centre"]]
    if n_win:
        valid_i = valid.to(torch.int64)
        threshold = (t["total_mass"].to(torch.float64) / 255.0) / p.dot_ratio
        valid_mass = _window_sums(valid_i * t["pattern"], t["corners"]).to(torch.float64)
        test1 = valid_mass / 255.0 > threshold
        n_valid = _window_sums(valid_i, t["corners"])
        disp_sum = _window_sums(torch.where(valid, disp8, 0.0).to(torch.int64), t["corners"])
        mean8 = disp_sum.to(torch.float64) / n_valid.clamp(min=1).to(torch.float64)
        dinf = torch.where(valid, disp8, torch.inf).reshape(b, -1)
        g = (dinf[:, t["dot_index"]] - mean8[:, t["dot_window"]]).abs() * t["dot_weight"]
        inlier_mass = torch.where(g < p.inlier_distance * steps, t["dot_mass"], 0.0)
        inlier_sum = torch.zeros((b, n_win), dtype=torch.float64, device=dev)
        inlier_sum.index_add_(1, t["dot_window"], inlier_mass)
        test2 = inlier_sum / 255.0 > threshold
        accepted = test1 & test2 & flat_valid[:, t["centre"]]

    # 4.-5. Per accepted dot k / round(depth * scale), then the nearest accepted dot fills.
    k, scale = p.noise_numerator, p.noise_depth_scale
    dot_depth = p.focal_baseline / (centre_disp8 / steps)
    per_dot = k / torch.round(dot_depth * scale)
    nan = torch.full((), torch.nan, dtype=torch.float64, device=dev)
    per_dot_ext = torch.cat(
        [torch.where(accepted & torch.isfinite(dot_depth), per_dot, nan), nan.expand(b, 1)], dim=1
    )
    fill = t["fill"]
    filled = per_dot_ext[:, fill[0]]
    for j in range(1, fill.shape[0]):
        filled = torch.where(torch.isnan(filled), per_dot_ext[:, fill[j]], filled)
    kk = torch.round((filled.reshape(b, h, w) + noise * p.noise_std) + 0.5)
    out = (k / kk) / scale
    out = torch.where(kk > 0, out, torch.zeros((), dtype=out.dtype, device=dev))
    return out.to(torch.float32)
