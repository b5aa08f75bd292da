"""SimKinect, fast: bit-identical to the reference loops, over 100x quicker.

Two implementations of the same arithmetic: compiled kernels (:mod:`data.simkinect.kernels`,
numba; used by :func:`add_kinect_noise`) and vectorised numpy + OpenCV
(:func:`noise_from_draws_numpy`, kept as a cross-check and as the blueprint of the torch
version). ``filterDisp`` is recast over the precomputed :class:`FilterPlan`:

* acceptance of a window depends only on the input disparity, never on the fill, so
  all windows are tested at once; window sums of mass, valid count and disparity come
  from integral images (numpy) or sliding column sums (kernels), and the inlier test
  visits only each window's dots;
* the sequential fill equals "the nearest accepted dot within ``fill_radius_sq``, ties
  to the dot first in raster order", read from the plan's per-pixel candidate lists.

Exactness: the filter works on ``disp8 = disparity * disparity_steps``, integers (stored
as float64 in numpy, int32 / int64 with -1 for invalid in the kernels). Scaling by a power of two commutes with IEEE rounding, so every comparison
gives the same answer as the reference's, and sums of these integers are exact in any
order: int64 in the kernels; float64 in the numpy path while below 2**53 (checked, with
an int64 fallback beyond).
"""

from __future__ import annotations

import functools
from typing import Any

import cv2
import numpy as np

from data.simkinect.normals import standard_normal
from data.simkinect.params import (
    KinectNoiseParams,
    checked_depth,
    checked_generator,
    resolve_params,
    validated_depth,
)
from data.simkinect.pattern import dot_pattern
from data.simkinect.plan import FilterPlan, filter_plan

_EXACT_LIMIT = float(2**53)


def add_kinect_noise(
    depth: np.ndarray,
    rng: np.random.Generator,
    params: KinectNoiseParams | None = None,
    **overrides: Any,
) -> np.ndarray:
    """Kinect-like noisy copy of ``depth`` ((H, W) float metres, 0 = invalid) -> (H, W) float32.

    Same draws and same output, bit for bit, as :func:`add_kinect_noise_reference`:
    ``rng.normal(0, shift_std, (H, W, 2))`` then ``rng.normal(size=(H, W))``. NaN, inf
    and negative depths count as invalid. Keyword overrides go to :class:`KinectNoiseParams`.
    """
    p = resolve_params(params, overrides)
    arr = validated_depth(depth)
    checked_generator(rng)
    h, w = arr.shape
    # standard_normal * std is what normal(0, std) computes (0 + std * x), so the kernel
    # scales and casts. One call of 3 H W normals draws the same numbers as the two calls
    # (shifts, then noise), compiled for PCG64 (data.simkinect.normals).
    draws = standard_normal(rng, 3 * h * w)
    shifts = draws[: 2 * h * w].reshape(h, w, 2)
    noise = draws[2 * h * w :].reshape(h, w)
    return _compiled_model(arr, shifts, noise, p, p.shift_std)


def noise_from_draws(
    depth: np.ndarray,
    shifts: np.ndarray,
    noise: np.ndarray,
    p: KinectNoiseParams,
    shift_scale: float = 1.0,
) -> np.ndarray:
    """The model on pre-drawn noise, compiled: ``depth`` (H, W) float m; ``shifts``
    (H, W, 2) px (x, y), used as ``float32(shifts * shift_scale)``; ``noise`` (H, W)
    float64 standard normal. Returns (H, W) float32 metres."""
    return _compiled_model(validated_depth(depth), shifts, noise, p, shift_scale)


def _compiled_model(
    depth: np.ndarray, shifts: np.ndarray, noise: np.ndarray, p: KinectNoiseParams, shift_scale: float
) -> np.ndarray:
    from data.simkinect import kernels  # numba compiles (or loads its cache) on first use

    h, w = depth.shape
    if shifts.shape != (h, w, 2) or noise.shape != (h, w):
        raise ValueError(f"draws of shapes {shifts.shape} and {noise.shape} do not fit a {h}x{w} image")
    plan = filter_plan(h, w, p.window, float(p.weight_scale), p.fill_radius_sq)
    steps = float(p.disparity_steps)
    if depth.dtype in (np.float32, np.float64):
        clean = np.empty((h, w))
        kernels.clean_kernel(depth, clean)
    else:  # float16 / longdouble: no compiled specialisation
        clean = checked_depth(depth)
    maps = np.empty((h, w, 2), np.float32)
    kernels.shift_maps_kernel(np.ascontiguousarray(shifts), float(shift_scale), maps)
    shifted = cv2.remap(clean, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    inv8 = p.invalid_disparity * steps
    disp8 = np.empty((h, w), np.int32 if inv8 <= 2**31 else np.int64)
    kernels.disparity_kernel(shifted, p.focal_baseline * steps, p.depth_epsilon, inv8, disp8)
    per_dot = np.empty(plan.n_windows + 1)
    kernels.accept_kernel(
        disp8,
        dot_pattern(h, w),
        p.window,
        plan.centre,
        plan.row_start,
        plan.dot_start,
        plan.dot_slot,
        plan.slot_offset,
        plan.slot_weight,
        plan.total_mass,
        float(p.dot_ratio),
        p.inlier_distance * steps,
        float(p.focal_baseline),
        steps,
        float(p.noise_numerator),
        float(p.noise_depth_scale),
        per_dot,
    )
    out = np.empty(h * w, np.float32)
    kernels.fill_noise_kernel(
        per_dot,
        plan.fill,
        np.ascontiguousarray(noise, dtype=np.float64).reshape(-1),
        float(p.noise_std),
        float(p.noise_numerator),
        float(p.noise_depth_scale),
        out,
    )
    return out.reshape(h, w)


@functools.lru_cache(maxsize=8)
def _pixel_grid(height: int, width: int) -> np.ndarray:
    """(H, W, 2) float32 pixel coordinates (x, y)."""
    grid = np.empty((height, width, 2), np.float32)
    grid[..., 0] = np.arange(width, dtype=np.float32)[None, :]
    grid[..., 1] = np.arange(height, dtype=np.float32)[:, None]
    grid.setflags(write=False)
    return grid


def shifted_depth(depth: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """Step 1: (H, W) float64 depth resampled at pixel + shift, bilinear, outside = 0."""
    h, w = depth.shape
    maps = shifts + _pixel_grid(h, w)
    np.maximum(maps, 0.0, out=maps)
    np.minimum(maps, np.array([w, h], np.float32), out=maps)
    return cv2.remap(depth, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)


def noise_from_draws_numpy(
    depth: np.ndarray, shifts: np.ndarray, noise: np.ndarray, p: KinectNoiseParams
) -> np.ndarray:
    """:func:`noise_from_draws` in vectorised numpy + OpenCV, for float32 ``shifts``."""
    h, w = depth.shape
    plan = filter_plan(h, w, p.window, float(p.weight_scale), p.fill_radius_sq)
    steps = float(p.disparity_steps)
    inv8 = p.invalid_disparity * steps

    # 2. disp8 = round(fb / (d + eps) * steps), the same number as the reference's
    # disparity * steps; invalid where the resampled depth is 0 or the disparity too big.
    shifted = shifted_depth(depth, shifts)
    disp8 = np.add(shifted, p.depth_epsilon)
    np.divide(p.focal_baseline * steps, disp8, out=disp8)
    np.rint(disp8, out=disp8)
    valid = (disp8 < inv8) & (shifted > 0)

    accepted, centre_disp8 = _accepted_windows(disp8, valid, plan, p, inv8)

    # 4.-5. per accepted dot: k / round(depth * scale); disparity 0 (depth inf) is invalid.
    k, scale = p.noise_numerator, p.noise_depth_scale
    with np.errstate(divide="ignore", invalid="ignore"):
        dot_depth = p.focal_baseline / (centre_disp8 / steps)
        per_dot = k / np.round(dot_depth * scale)
    per_dot_ext = np.full(plan.n_windows + 1, np.nan)
    per_dot_ext[:-1] = np.where(accepted & np.isfinite(dot_depth), per_dot, np.nan)

    filled = _fill(per_dot_ext, plan)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = noise * p.noise_std
        t += filled.reshape(h, w)
        t += 0.5
        np.rint(t, out=t)
        out = np.divide(k, t)
        out /= scale
        out[~(t > 0)] = 0.0
    return out.astype(np.float32).reshape(h, w)


def _window_sums(values: np.ndarray, plan: FilterPlan, sdepth: int) -> np.ndarray:
    """(K,) sums of ``values`` (H, W) over the plan's windows, via an integral image."""
    integral = cv2.integral(values, sdepth=sdepth).ravel()
    c = plan.corners
    return integral[c[0]] - integral[c[1]] - integral[c[2]] + integral[c[3]]


def _accepted_windows(
    disp8: np.ndarray, valid: np.ndarray, plan: FilterPlan, p: KinectNoiseParams, inv8: float
) -> tuple[np.ndarray, np.ndarray]:
    """Step 3 tests: (K,) bool accepted windows and (K,) float64 centre disp8."""
    if plan.n_windows == 0:
        return np.zeros(0, bool), np.zeros(0)
    h, w = disp8.shape
    pattern = dot_pattern(h, w)
    valid_u8 = valid.view(np.uint8)
    dv = np.where(valid, disp8, 0.0)

    # Test 1 on integer masses; the float expressions are the reference's.
    valid_mass = _window_sums(pattern * valid_u8, plan, cv2.CV_32S if h * w < 2**23 else cv2.CV_64F)
    threshold = (plan.total_mass / 255.0) / p.dot_ratio
    test1 = valid_mass / 255.0 > threshold

    n_valid = _window_sums(valid_u8, plan, cv2.CV_32S)
    if float(dv.max(initial=0.0)) * h * w < _EXACT_LIMIT:
        disp_sum = _window_sums(dv, plan, cv2.CV_64F)
    else:  # exact int64 integral; only reached for absurd near-zero depths on huge images
        integral = np.zeros((h + 1, w + 1), np.int64)
        integral[1:, 1:] = dv.astype(np.int64).cumsum(0).cumsum(1)
        c, flat = plan.corners, integral.ravel()
        disp_sum = (flat[c[0]] - flat[c[1]] - flat[c[2]] + flat[c[3]]).astype(np.float64)
    mean8 = disp_sum / np.maximum(n_valid, 1)

    # Test 2: |d - mean| * weight < inlier distance, on the window's valid dots. Invalid
    # disparities become inf so that they can never be inliers.
    dinf = np.where(valid, disp8, np.inf).ravel()
    g = dinf[plan.dot_index]
    g -= mean8[plan.dot_window]
    np.abs(g, out=g)
    g *= plan.dot_weight
    inlier_mass = np.where(g < p.inlier_distance * float(p.disparity_steps), plan.dot_mass, 0.0)
    test2 = np.add.reduceat(inlier_mass, plan.dot_start) / 255.0 > threshold

    centre_valid = valid.ravel()[plan.centre]
    accepted = test1 & test2 & centre_valid
    return accepted, disp8.ravel()[plan.centre]


def _fill(per_dot_ext: np.ndarray, plan: FilterPlan) -> np.ndarray:
    """(P,) value of the first accepted candidate of each pixel (NaN where none)."""
    fill = plan.fill
    out = per_dot_ext[fill[0]]
    if fill.shape[0] == 1:
        return out
    pending = np.flatnonzero(np.isnan(out) & (fill[1] < plan.n_windows))
    for j in range(1, fill.shape[0]):
        if pending.size == 0:
            break
        v = per_dot_ext[fill[j, pending]]
        found = ~np.isnan(v)
        out[pending[found]] = v[found]
        pending = pending[~found]
        if j + 1 < fill.shape[0]:
            pending = pending[fill[j + 1, pending] < plan.n_windows]
    return out
