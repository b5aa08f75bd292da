"""SimKinect as direct sequential loops: the executable specification.

This mirrors the order of operations of ankurhanda/simkinect ``add_noise.py`` (Gaussian
pixel shifts, disparity quantisation, ``filterDisp`` window by window, the final
disparity-like noise). It is slow (about a second per 640x480 frame) and exists to be
read and to check :func:`data.simkinect.add_kinect_noise` against, bit for bit. The
deviations from the original are listed in the :mod:`data.simkinect` docstring.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from data.simkinect.params import KinectNoiseParams, checked_depth, checked_generator, resolve_params
from data.simkinect.pattern import dot_pattern


def add_kinect_noise_reference(
    depth: np.ndarray,
    rng: np.random.Generator,
    params: KinectNoiseParams | None = None,
    **overrides: Any,
) -> np.ndarray:
    """Kinect-like noisy copy of ``depth`` ((H, W) float metres, 0 = invalid) -> (H, W) float32.

    Draws ``rng.normal(0, shift_std, (H, W, 2))`` (x, y pixel shifts), then
    ``rng.normal(size=(H, W))`` (final noise).
    """
    p = resolve_params(params, overrides)
    clean = checked_depth(depth)
    checked_generator(rng)
    h, w = clean.shape
    shifts = rng.normal(0.0, p.shift_std, size=(h, w, 2)).astype(np.float32)
    noise = rng.normal(size=(h, w))
    return reference_from_draws(clean, shifts, noise, p)


def reference_from_draws(
    depth: np.ndarray, shifts: np.ndarray, noise: np.ndarray, p: KinectNoiseParams
) -> np.ndarray:
    """The model on pre-drawn noise: ``depth`` (H, W) float64 m, already checked;
    ``shifts`` (H, W, 2) float32 px (x, y); ``noise`` (H, W) float64 standard normal."""
    h, w = depth.shape

    # 1. Gaussian pixel shifts and bilinear resampling (outside neighbours count as 0).
    xp, yp = np.meshgrid(np.linspace(0, w - 1, w), np.linspace(0, h - 1, h))
    xp = xp.astype(np.float32)
    yp = yp.astype(np.float32)
    x_map = np.minimum(np.maximum(xp + shifts[:, :, 0], 0.0), w)
    y_map = np.minimum(np.maximum(yp + shifts[:, :, 1], 0.0), h)
    shifted = cv2.remap(
        depth, x_map, y_map, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0
    )

    # 2. Depth to disparity, quantised to 1 / disparity_steps px.
    steps = float(p.disparity_steps)
    disp = p.focal_baseline / (shifted + p.depth_epsilon)
    disp = np.round(disp * steps) / steps
    disp[shifted <= 0] = p.invalid_disparity

    # 3. filterDisp.
    out_disp = filter_disparity_reference(disp, dot_pattern(h, w), p)

    # 4. Disparity back to depth.
    with np.errstate(divide="ignore"):
        out_depth = p.focal_baseline / out_disp
    out_depth[(out_disp == p.invalid_disparity) | ~np.isfinite(out_depth)] = 0.0

    # 5. Disparity-like noise on a depth_scale grid; invalid (0) depth gives 0 here.
    k, scale = p.noise_numerator, p.noise_depth_scale
    with np.errstate(divide="ignore", invalid="ignore"):
        noisy = (k / np.round((k / np.round(out_depth * scale)) + noise * p.noise_std + 0.5)) / scale
    noisy[~np.isfinite(noisy) | (noisy < 0)] = 0.0
    return noisy.astype(np.float32)


def filter_disparity_reference(disp: np.ndarray, pattern: np.ndarray, p: KinectNoiseParams) -> np.ndarray:
    """``filterDisp``: (H, W) float64 quantised disparity -> (H, W) filtered disparity.

    ``pattern`` is the (>= H, >= W) uint8 dot pattern. Invalid output is
    ``p.invalid_disparity``.
    """
    size = p.window
    center = size // 2
    xf, yf = np.meshgrid(np.linspace(0, size - 1, size), np.linspace(0, size - 1, size))
    xf = xf - center
    yf = yf - center
    sqr_radius = xf**2 + yf**2
    vals = sqr_radius * p.weight_scale**2
    vals[vals == 0] = 1
    weights = 1 / vals
    fill_weights = 1 / (1 + sqr_radius)
    fill_weights[sqr_radius > p.fill_radius_sq] = -1.0

    invalid = p.invalid_disparity
    steps = float(p.disparity_steps)
    rows, cols = disp.shape
    # The original's loop bound: windows start at 0 .. H - size - 1, so the centres stop
    # one short of the last possible one.
    lim_rows = min(rows - size, pattern.shape[0] - size)
    lim_cols = min(cols - size, pattern.shape[1] - size)

    out_disp = np.ones_like(disp) * invalid
    interpolation_map = np.zeros_like(disp)
    for r in range(lim_rows):
        for c in range(lim_cols):
            if pattern[r + center, c + center] == 0:
                continue
            window = disp[r : r + size, c : c + size]
            dot_win = pattern[r : r + size, c : c + size]
            valid = window < invalid

            # Test 1: enough of the window's dot mass lies on valid disparities.
            n_thresh = np.sum(dot_win) / 255.0
            n_valids = np.sum(dot_win[valid]) / 255.0
            if not n_valids > n_thresh / p.dot_ratio:
                continue

            # Test 2: enough of it lies on inliers of the window mean.
            mean = np.mean(window[valid])
            diffs = np.abs(window - mean) * weights
            inlier_dots = np.where(valid, dot_win, 0) * np.where(diffs < p.inlier_distance, 1, 0)
            n_valids = np.sum(inlier_dots) / 255.0
            if not n_valids > n_thresh / p.dot_ratio:
                continue

            accu = window[center, center]
            if not accu < invalid:
                # The original asserts here; an invalid centre is skipped instead.
                continue
            out_disp[r + center, c + center] = round(accu * steps) / steps

            # Fill: a pixel keeps the value of the dot with the largest fill weight so far;
            # equal weights keep the earlier dot (strict <).
            interpolation_window = interpolation_map[r : r + size, c : c + size]
            disp_data_window = out_disp[r : r + size, c : c + size]
            substitutes = interpolation_window < fill_weights
            interpolation_window[substitutes] = fill_weights[substitutes]
            disp_data_window[substitutes] = out_disp[r + center, c + center]
    return out_disp
