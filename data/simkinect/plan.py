"""Per-image-size tables that turn ``filterDisp`` into gathers and sums.

Which windows are tested, which dots each window holds, and which accepted dot may fill
each pixel depend only on the dot pattern and the image size, so they are built once
per (size, window parameters) and reused by the numpy and torch implementations.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from data.simkinect.pattern import dot_pattern


@dataclass(frozen=True)
class FilterPlan:
    """Index tables for one image size. K windows, E (window, dot) pairs, P = H * W.

    Flat indices are row-major into the (H, W) image unless said otherwise.
    """

    height: int
    width: int
    centre: np.ndarray
    """(K,) int64 centres of the windows whose centre is a dot, in raster order."""
    corners: np.ndarray
    """(4, K) int64 flat indices into the (H + 1, W + 1) integral image: bottom-right,
    top-right, bottom-left, top-left, so ``sum = I[0] - I[1] - I[2] + I[3]``."""
    dot_index: np.ndarray
    """(E,) int64 the dots of window 0, then of window 1, ... (raster order inside)."""
    dot_start: np.ndarray
    """(K,) int64 start of each window's dots in ``dot_index`` (every window has >= 1)."""
    dot_window: np.ndarray
    """(E,) int64 window id of each pair."""
    dot_mass: np.ndarray
    """(E,) float64 pattern value of each dot."""
    dot_weight: np.ndarray
    """(E,) float64 window weight ``1 / (r^2 * weight_scale^2)`` (centre 1) of each dot."""
    total_mass: np.ndarray
    """(K,) int64 sum of the pattern over each window."""
    dot_slot: np.ndarray
    """(E,) uint8 / uint16 position of each pair's dot in its window, ``dy * window + dx``
    (compact form of ``dot_index`` for the compiled kernels)."""
    slot_offset: np.ndarray
    """(window^2,) int64 flat image offset of each slot from the window centre."""
    slot_weight: np.ndarray
    """(window^2,) float64 window weight of each slot."""
    row_start: np.ndarray
    """(R + 1,) int64: windows whose top row is ``t`` are ``row_start[t] .. row_start[t + 1]``
    (R = H - window windows rows, the original's loop bound)."""
    fill: np.ndarray
    """(F, P) int32 candidate windows of each pixel, best first: nearest dot within
    ``fill_radius_sq``, ties to the dot first in raster order; K pads."""

    @property
    def n_windows(self) -> int:
        return int(self.centre.size)


def window_weights(window: int, weight_scale: float) -> np.ndarray:
    """(window, window) float64 weights ``1 / (r^2 * weight_scale^2)``, the centre's 1."""
    half = window // 2
    d = np.arange(window, dtype=np.float64) - half
    sqr_radius = d[None, :] ** 2 + d[:, None] ** 2
    vals = sqr_radius * weight_scale**2
    vals[vals == 0] = 1
    return 1 / vals


@functools.lru_cache(maxsize=8)
def filter_plan(height: int, width: int, window: int, weight_scale: float, fill_radius_sq: int) -> FilterPlan:
    """Tables for an (height, width) image; cached for the last few sizes."""
    pattern = dot_pattern(height, width)
    half = window // 2
    # The original's loop bound: top-left corners 0 .. H - window - 1.
    lim_rows, lim_cols = max(height - window, 0), max(width - window, 0)
    cy, cx = np.nonzero(pattern[half : half + lim_rows, half : half + lim_cols])
    cy, cx = cy + half, cx + half
    centre = cy * width + cx
    top, left = cy - half, cx - half
    w1 = width + 1
    corners = np.stack(
        [
            (top + window) * w1 + left + window,
            top * w1 + left + window,
            (top + window) * w1 + left,
            top * w1 + left,
        ]
    ).astype(np.int64)

    weights = window_weights(window, weight_scale)
    oy, ox = np.meshgrid(np.arange(window) - half, np.arange(window) - half, indexing="ij")
    oy, ox = oy.ravel(), ox.ravel()
    if centre.size:
        values = pattern[cy[:, None] + oy[None, :], cx[:, None] + ox[None, :]]  # (K, window^2)
    else:
        values = np.zeros((0, window * window), np.uint8)
    win_id, slot = np.nonzero(values)
    dot_index = centre[win_id] + oy[slot] * width + ox[slot]
    counts = np.bincount(win_id, minlength=centre.size)
    dot_start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    total_mass = values.sum(axis=1, dtype=np.int64)

    fill = _fill_candidates(height, width, cy, cx, fill_radius_sq)
    row_start = np.searchsorted(top, np.arange(lim_rows + 1)).astype(np.int64)
    plan = FilterPlan(
        height=height,
        width=width,
        centre=centre.astype(np.int64),
        corners=corners,
        dot_index=dot_index.astype(np.int64),
        dot_start=dot_start,
        dot_window=win_id.astype(np.int64),
        dot_mass=values[win_id, slot].astype(np.float64),
        dot_weight=weights.ravel()[slot],
        total_mass=total_mass,
        dot_slot=slot.astype(np.uint8 if window * window <= 256 else np.uint16),
        slot_offset=(oy * width + ox).astype(np.int64),
        slot_weight=weights.ravel().copy(),
        row_start=row_start,
        fill=fill,
    )
    for value in vars(plan).values():
        if isinstance(value, np.ndarray):
            value.setflags(write=False)  # shared through the cache
    return plan


def _fill_candidates(height: int, width: int, cy: np.ndarray, cx: np.ndarray, radius_sq: int) -> np.ndarray:
    """(F, H * W) candidate windows per pixel in fill priority order, padded with K."""
    k = cy.size
    r = int(np.floor(np.sqrt(radius_sq)))
    oy, ox = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    keep = oy**2 + ox**2 <= radius_sq
    oy, ox = oy[keep], ox[keep]
    # Offset o = dot - pixel; priority (r^2, oy, ox): nearest, then the dot first in raster order.
    rank = np.lexsort((ox, oy, oy**2 + ox**2))
    oy, ox = oy[rank], ox[rank]
    pix = ((cy[:, None] - oy[None, :]) * width + (cx[:, None] - ox[None, :])).ravel()
    prio = np.broadcast_to(np.arange(oy.size), (k, oy.size)).ravel()
    win = np.broadcast_to(np.arange(k)[:, None], (k, oy.size)).ravel()
    order = np.lexsort((prio, pix))
    pix, win = pix[order], win[order]
    n_pix = height * width
    per_pixel = np.bincount(pix, minlength=n_pix)
    n_fill = max(int(per_pixel.max(initial=0)), 1)
    first = np.concatenate([[0], np.cumsum(per_pixel)[:-1]])
    slot = np.arange(pix.size) - first[pix]
    fill = np.full((n_fill, n_pix), k, np.int32)
    fill[slot, pix] = win
    return fill
