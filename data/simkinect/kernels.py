"""Compiled (numba) kernels of the fast SimKinect path: three passes over the image.

Same arithmetic, operation for operation, as :mod:`data.simkinect.fast`'s numpy code and
hence as the reference: float32 shift maps, ``cv2.remap``'s bilinear rule (coordinates
rounded to 1/32 px half to even, exact float32 weights, float64 sums in OpenCV's order,
outside neighbours 0), float64 disparities, exact int64 window sums. No fastmath, so no
contraction into fused multiply-adds; ``error_model="numpy"`` so x / 0 is inf as in numpy.
"""

from __future__ import annotations

import numba
import numpy as np

_JIT = dict(nopython=True, nogil=True, cache=True, error_model="numpy")


@numba.jit(**_JIT)
def pad_kernel(depth, padded):  # pragma: no cover - jitted
    """Copy (H, W) float ``depth`` into (H + 2, W + 2) float64 ``padded``; NaN, inf and
    negative values become 0, as do the two extra rows and columns."""
    h, w = depth.shape
    for y in range(h + 2):
        for x in range(w + 2):
            v = np.float64(depth[y, x]) if (y < h and x < w) else 0.0
            padded[y, x] = v if (v >= 0.0 and v < np.inf) else 0.0


@numba.jit(**_JIT)
def disparity_kernel(
    padded, shifts, shift_scale, fb_steps, eps, inv8, disp8, valid
):  # pragma: no cover - jitted
    """Steps 1-2. ``padded`` (H + 2, W + 2) f64: the depth with two zero rows and columns
    after it, standing for everything outside; ``shifts`` (H, W, 2) raw draws, used as
    ``float32(shift * shift_scale)``; writes ``disp8`` (H, W) f64 and ``valid`` (H, W) u1."""
    h, w = disp8.shape
    f32 = np.float32
    wmax, hmax, zero = f32(w), f32(h), f32(0.0)
    tab, inv_tab, one = f32(32.0), f32(1.0 / 32.0), f32(1.0)
    for y in range(h):
        fy = f32(y)
        for x in range(w):
            sx = f32(x) + f32(shifts[y, x, 0] * shift_scale)
            sy = fy + f32(shifts[y, x, 1] * shift_scale)
            if sx < zero:
                sx = zero
            if sy < zero:
                sy = zero
            if sx > wmax:
                sx = wmax
            if sy > hmax:
                sy = hmax
            xi = np.int64(np.rint(sx * tab))  # x * 32 is exact; rint rounds half to even
            yi = np.int64(np.rint(sy * tab))
            x0, y0 = xi >> 5, yi >> 5  # in [0, W] and [0, H]: inside the padding
            ax = f32(xi & 31) * inv_tab
            ay = f32(yi & 31) * inv_tab
            w00 = np.float64((one - ay) * (one - ax))
            w01 = np.float64((one - ay) * ax)
            w10 = np.float64(ay * (one - ax))
            w11 = np.float64(ay * ax)
            d = ((padded[y0, x0] * w00 + padded[y0, x0 + 1] * w01) + padded[y0 + 1, x0] * w10) + padded[
                y0 + 1, x0 + 1
            ] * w11
            q = np.rint(fb_steps / (d + eps))
            disp8[y, x] = q
            valid[y, x] = 1 if (q < inv8 and d > 0.0) else 0


@numba.jit(**_JIT)
def accept_kernel(
    disp8,
    valid,
    pattern,
    centre,
    corners,
    dot_index,
    dot_start,
    dot_mass,
    dot_weight,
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

    Writes ``per_dot[k] = numerator / round(depth_k * depth_scale)`` for accepted windows,
    NaN otherwise (``per_dot`` has K + 1 entries, the last one NaN)."""
    h, w = disp8.shape
    # One exact int64 integral image, interleaved: valid count, valid dot mass, valid disp8.
    integral = np.empty((h + 1, w + 1, 3), np.int64)
    integral[0, :, :] = 0
    for y in range(h):
        integral[y + 1, 0, :] = 0
        rn = np.int64(0)
        rm = np.int64(0)
        rs = np.int64(0)
        for x in range(w):
            if valid[y, x]:
                rn += 1
                rm += pattern[y, x]
                rs += np.int64(disp8[y, x])
            integral[y + 1, x + 1, 0] = integral[y, x + 1, 0] + rn
            integral[y + 1, x + 1, 1] = integral[y, x + 1, 1] + rm
            integral[y + 1, x + 1, 2] = integral[y, x + 1, 2] + rs
    sums = integral.reshape(-1)
    d_flat = disp8.reshape(-1)
    v_flat = valid.reshape(-1)
    n_windows = centre.shape[0]
    for k in range(n_windows + 1):
        per_dot[k] = np.nan
    for k in range(n_windows):
        c = centre[k]
        if not v_flat[c]:
            continue  # the original asserts here (see the package docstring)
        br, tr, bl, tl = 3 * corners[0, k], 3 * corners[1, k], 3 * corners[2, k], 3 * corners[3, k]
        threshold = (total_mass[k] / 255.0) / dot_ratio
        mass = sums[br + 1] - sums[tr + 1] - sums[bl + 1] + sums[tl + 1]
        if not mass / 255.0 > threshold:
            continue
        n = sums[br] - sums[tr] - sums[bl] + sums[tl]
        s = sums[br + 2] - sums[tr + 2] - sums[bl + 2] + sums[tl + 2]
        mean8 = np.float64(s) / np.float64(n)
        inlier = 0.0
        end = dot_start[k + 1] if k + 1 < n_windows else dot_index.shape[0]
        for e in range(dot_start[k], end):
            j = dot_index[e]
            if v_flat[j] and abs(d_flat[j] - mean8) * dot_weight[e] < thr8:
                inlier += dot_mass[e]
        if not inlier / 255.0 > threshold:
            continue
        depth = fb / (d_flat[c] / steps)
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
        out[i] = np.float32((numerator / t) / depth_scale) if t > 0.0 else np.float32(0.0)
