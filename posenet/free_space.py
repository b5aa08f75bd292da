"""A mug's handle from the free space around it, for a camera that looks down on it.

Seen from above, a mug's handle shows in the depth image mostly as *no* depth: its top is
about 1 cm wide, and SimKinect (like a real structured-light sensor) drops every pixel whose
9x9 window straddles a depth edge, so the handle's few pixels fall out with the rim's. The
point search of :mod:`posenet.tabletop` then finds no handle, and its fallback ("behind the
body, away from the camera") means nothing from above. What the depth does show is where
the table is seen: a pixel that sees the table through a point proves that point empty. The
body and its band of dropped pixels block the table all round; the handle blocks it further
out, in one direction.

:func:`free_space_handle` walks out from the body axis in ``free_space_bins`` azimuths, in
the table plane, at two heights of the handle (``free_space_heights`` of the body's height):
each point is projected into the depth image, and it is *free* where the pixel's depth lies
more than ``free_space_tolerance_m`` beyond it and the pixel sees the table (its depth at
most ``free_space_table_tolerance_m`` short of the table's), at both heights: the inside of
a neighbouring mug lies beyond the point too, but is not free (its floor stands a
centimetre above the table), so a neighbour that touches the mug is not taken for its
handle. An azimuth's extent is the first distance from the axis with two free steps in a
row (none within the search: a neighbour or the image's edge blocks it, and the azimuth
takes no part). The handle is the
azimuth whose extent, smoothed over five bins, exceeds the median extent by the most, if by
``free_space_min_excess_m``; its direction is the mean of the bins around it whose excess is
at least half the peak's.

Only for a camera within ``free_space_max_tilt_deg`` of the table normal (seen from the
mug): from there the handle's top, at about 0.9 of the body's height and 0.4 of its radius
or more beyond it, cannot hide behind the body, so a blocked azimuth is the handle and not
the body's shadow. All positions are in the camera frame (OpenCV), metres.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from data.rotations import plane_basis
from posenet.rim_ring import looks_down


class UprightBody(Protocol):
    """An upright body (:class:`posenet.tabletop.Body`): ``axis`` (3,) a point of its axis on
    the table, ``R`` (3, 3) with y the table normal, ``radius``, ``reach`` (a mug handle's,
    beyond the body) and ``height``, metres."""

    axis: np.ndarray
    R: np.ndarray
    radius: float
    reach: float
    height: float


class FreeSpaceSettings(Protocol):
    """The settings read here (:class:`posenet.tabletop.TabletopPrior` has them all)."""

    free_space_max_tilt_deg: float
    free_space_heights: tuple[float, ...]
    free_space_tolerance_m: float
    free_space_band_m: float
    free_space_step_m: float
    free_space_bins: int
    free_space_min_excess_m: float
    free_space_table_tolerance_m: float
    reach_factor: float
    beyond_m: float


def looks_down_on(body: UprightBody, prior: FreeSpaceSettings) -> bool:
    """Whether the camera (the origin) sees ``body`` within ``free_space_max_tilt_deg`` of
    the table normal."""
    return looks_down(body.R[:, 1], prior.free_space_max_tilt_deg, sight=body.axis)


def free_extents(body: UprightBody, depth: np.ndarray, K: np.ndarray, prior: FreeSpaceSettings,
                 directions: np.ndarray) -> np.ndarray:
    """(B,) distance from the body axis (m) at which each of the unit ``directions`` (B, 3),
    in the table plane, first holds two free steps in a row (``inf`` when none does within
    the handle's search: ``reach_factor`` times the reach, plus the band and ``beyond_m``).
    ``depth`` (H, W) metres, 0 invalid; ``K`` its intrinsics."""
    n = body.R[:, 1]
    far = body.radius + prior.free_space_band_m + prior.reach_factor * body.reach + prior.beyond_m
    rho = np.arange(body.radius, far, prior.free_space_step_m)
    if len(rho) < 2:
        return np.full(len(directions), np.inf)
    H, W = depth.shape
    free = np.ones((len(directions), len(rho)), dtype=bool)
    for fraction in prior.free_space_heights:
        p = body.axis + fraction * body.height * n + rho[None, :, None] * directions[:, None, :]
        z = p[..., 2]
        ahead = z > 1e-6
        zs = np.where(ahead, z, 1.0)
        u = np.round(K[0, 0] * p[..., 0] / zs + K[0, 2]).astype(np.int64)
        v = np.round(K[1, 1] * p[..., 1] / zs + K[1, 2]).astype(np.int64)
        inside = ahead & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        seen = np.zeros_like(z)
        seen[inside] = depth[v[inside], u[inside]]
        rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(z)], axis=-1)
        along = rays @ n
        table_depth = (n @ body.axis) / np.where(np.abs(along) > 1e-9, along, 1e-9)
        free &= (seen > z + prior.free_space_tolerance_m) & (seen > table_depth - prior.free_space_table_tolerance_m)
    twice = free[:, :-1] & free[:, 1:]
    return np.where(twice.any(1), rho[np.argmax(twice, 1)], np.inf)


def free_space_handle(body: UprightBody, depth: np.ndarray, K: np.ndarray, prior: FreeSpaceSettings) -> np.ndarray | None:
    """Unit direction (3,) in the table plane from a mug's ``body`` axis to its handle, from
    the free space that ``depth`` (H, W, metres; intrinsics ``K``) shows around it (see the
    module docstring); None when the camera does not look down on it, fewer than a third of
    the azimuths are free within the search (the rest blocked by neighbours or the image's
    edge), or no azimuth reaches ``free_space_min_excess_m`` beyond the others."""
    if not looks_down_on(body, prior):
        return None
    u, w = plane_basis(body.R[:, 1])
    bins = prior.free_space_bins
    azimuth = np.arange(bins) * 2 * math.pi / bins
    directions = np.cos(azimuth)[:, None] * u + np.sin(azimuth)[:, None] * w
    extent = free_extents(body, np.asarray(depth, dtype=np.float64), np.asarray(K, dtype=np.float64), prior, directions)
    seen = np.isfinite(extent)
    if seen.sum() < bins / 3:
        return None
    excess = np.where(seen, extent - np.median(extent[seen]), 0.0)
    smooth = np.mean([np.roll(excess, s) for s in range(-2, 3)], axis=0)
    peak = int(np.argmax(smooth))
    if smooth[peak] < prior.free_space_min_excess_m:
        return None
    half = 0.5 * (excess[peak] if excess[peak] > 0 else smooth[peak])
    lo = hi = peak
    while excess[(lo - 1) % bins] >= half and hi - lo < bins // 4:
        lo -= 1
    while excess[(hi + 1) % bins] >= half and hi - lo < bins // 4:
        hi += 1
    d = directions[np.arange(lo, hi + 1) % bins].sum(0)
    return d / max(float(np.linalg.norm(d)), 1e-12)
