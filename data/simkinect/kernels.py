"""Compiled (numba) kernels of the fast SimKinect path: a few passes over the image.

Same arithmetic, operation for operation, as :mod:`data.simkinect.fast`'s numpy code and
hence as the reference: float32 shift maps for ``cv2.remap`` (which does the bilinear
resampling itself, as in the reference), float64 disparities, exact int64 window sums.
No fastmath, so no contraction into fused multiply-adds; ``error_model="numpy"`` so
x / 0 is inf as in numpy. Compiled code is cached next to this file (numba
``cache=True``): the first call in a fresh checkout compiles for several seconds, later
processes load it.
"""

from __future__ import annotations

import numba
import numpy as np

_JIT = dict(nopython=True, nogil=True, cache=True, error_model="numpy")


@numba.jit(**_JIT)
def clean_kernel(depth, clean):  # pragma: no cover - jitted
    """Copy (H, W) float ``depth`` into (H, W) float64 ``clean``, NaN, inf and negative
    values set to 0 (what :func:`data.simkinect.params.checked_depth` returns)."""
    h, w = depth.shape
    for y in range(h):
        for x in range(w):
            v = np.float64(depth[y, x])
            clean[y, x] = v if (v >= 0.0 and v < np.inf) else 0.0


@numba.jit(**_JIT)
def shift_maps_kernel(shifts, shift_scale, maps):  # pragma: no cover - jitted
    """Step 1's sampling maps: ``maps`` (H, W, 2) float32 = pixel (x, y) +
    ``float32(shifts * shift_scale)``, x clipped to [0, W] and y to [0, H]."""
    h, w = maps.shape[0], maps.shape[1]
    f32 = np.float32
    wmax, hmax, zero = f32(w), f32(h), f32(0.0)
    for y in range(h):
        fy = f32(y)
        for x in range(w):
            sx = f32(x) + f32(shifts[y, x, 0] * shift_scale)
            sy = fy + f32(shifts[y, x, 1] * shift_scale)
            maps[y, x, 0] = min(max(sx, zero), wmax)
            maps[y, x, 1] = min(max(sy, zero), hmax)


@numba.jit(**_JIT)
def disparity_kernel(shifted, fb_steps, eps, inv8, disp8):  # pragma: no cover - jitted
    """Step 2: ``disp8`` (H, W) integer ``round(fb * steps / (depth + eps))`` from the
    resampled (H, W) float64 depth, -1 where the depth is 0 or the disparity reaches the
    invalid marker (``disp8``'s dtype must hold every value below ``inv8``)."""
    h, w = disp8.shape
    for y in range(h):
        for x in range(w):
            d = shifted[y, x]
            q = np.rint(fb_steps / (d + eps))
            disp8[y, x] = q if (q < inv8 and d > 0.0) else -1


@numba.jit(**_JIT)
def accept_kernel(
    disp8,
    pattern,
    window,
    centre,
    row_start,
    dot_start,
    dot_slot,
    slot_offset,
    slot_weight,
    total_mass,
    dot_ratio,
    thr8,
    fb,
    steps,
    numerator,
    depth_scale,
    per_dot,
):  # pragma: no cover - jitted
    """Step 3 tests and the per-dot part of steps 4-5, on the :class:`FilterPlan` tables.

    ``disp8`` (H, W) integer disparity * steps, -1 invalid. Writes ``per_dot[k] =
    numerator / round(depth_k * depth_scale)`` for accepted windows, NaN otherwise
    (``per_dot`` has K + 1 entries, the last one NaN)."""
    h, w = disp8.shape
    half = window // 2
    d_flat = disp8.reshape(-1)
    p_flat = pattern.reshape(-1)
    n_windows = centre.shape[0]
    n_pairs = dot_slot.shape[0]
    for k in range(n_windows + 1):
        per_dot[k] = np.nan
    # Exact int64 sums over the window rows t .. t + window - 1, per column (slid down one
    # row at a time), then along the row by prefix sums: valid count, dot mass, disp8.
    col_n = np.zeros(w, np.int64)
    col_m = np.zeros(w, np.int64)
    col_s = np.zeros(w, np.int64)
    pre_n = np.zeros(w + 1, np.int64)
    pre_m = np.zeros(w + 1, np.int64)
    pre_s = np.zeros(w + 1, np.int64)
    for t in range(row_start.shape[0] - 1):
        if t == 0:
            for y in range(window):
                for x in range(w):
                    v = disp8[y, x]
                    if v >= 0:
                        col_n[x] += 1
                        col_m[x] += pattern[y, x]
                        col_s[x] += v
        else:
            for x in range(w):
                v = disp8[t - 1, x]
                if v >= 0:
                    col_n[x] -= 1
                    col_m[x] -= pattern[t - 1, x]
                    col_s[x] -= v
                v = disp8[t + window - 1, x]
                if v >= 0:
                    col_n[x] += 1
                    col_m[x] += pattern[t + window - 1, x]
                    col_s[x] += v
        if row_start[t] == row_start[t + 1]:
            continue
        for x in range(w):
            pre_n[x + 1] = pre_n[x] + col_n[x]
            pre_m[x + 1] = pre_m[x] + col_m[x]
            pre_s[x + 1] = pre_s[x] + col_s[x]
        row0 = (t + half) * w
        for k in range(row_start[t], row_start[t + 1]):
            c = centre[k]
            dc = d_flat[c]
            if dc < 0:
                continue  # the original asserts here (see the package docstring)
            left = c - row0 - half
            right = left + window
            threshold = (total_mass[k] / 255.0) / dot_ratio
            mass = pre_m[right] - pre_m[left]
            if not mass / 255.0 > threshold:
                continue
            mean8 = np.float64(pre_s[right] - pre_s[left]) / np.float64(pre_n[right] - pre_n[left])
            inlier = np.int64(0)
            end = dot_start[k + 1] if k + 1 < n_windows else n_pairs
            for e in range(dot_start[k], end):
                s = dot_slot[e]
                j = c + slot_offset[s]
                v = d_flat[j]
                if v >= 0 and abs(v - mean8) * slot_weight[s] < thr8:
                    inlier += p_flat[j]
            if not inlier / 255.0 > threshold:
                continue
            depth = fb / (dc / steps)
            if np.isfinite(depth):
                per_dot[k] = numerator / np.rint(depth * depth_scale)


@numba.jit(**_JIT)
def fill_noise_kernel(
    per_dot, fill, noise, noise_std, numerator, depth_scale, out
):  # pragma: no cover - jitted
    """Steps 3 (fill) and 5: each pixel takes its first accepted candidate, then the
    final noise. ``noise`` and ``out`` (float32) are flat (P,)."""
    n_fill, n_pix = fill.shape
    none = per_dot.shape[0] - 1
    # The final value depends only on the integer t = round(a + n * std + 0.5); tabulate
    # (numerator / t) / depth_scale, computed exactly as below, for the t that occur.
    a_max = 0.0
    for k in range(none):
        if per_dot[k] > a_max and per_dot[k] < np.inf:
            a_max = per_dot[k]
    n_tab = min(np.int64(a_max) + 64, 1 << 16)
    table = np.empty(n_tab, np.float32)
    table[0] = 0.0
    for t in range(1, n_tab):
        table[t] = np.float32((numerator / np.float64(t)) / depth_scale)
    for i in range(n_pix):
        a = np.nan
        for j in range(n_fill):
            k = fill[j, i]
            if k == none:
                break
            v = per_dot[k]
            if not np.isnan(v):
                a = v
                break
        if np.isnan(a):
            out[i] = 0.0
            continue
        t = np.rint((noise[i] * noise_std + a) + 0.5)
        if t > 0.0 and t < n_tab:
            out[i] = table[np.int64(t)]
        elif t > 0.0:
            out[i] = np.float32((numerator / t) / depth_scale)
        else:
            out[i] = 0.0
