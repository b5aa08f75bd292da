"""A mug seen from above, by the ring of dropped depth round its rim.

From above, a mug's rim is a depth edge on both sides (the table outside, the inside's floor
a mug's height below), and SimKinect, like a real structured-light sensor, drops every pixel
whose window straddles a depth edge: the rim shows in the depth image as a ring of invalid
pixels, a few pixels wide, round the floor of the mug's inside. That ring is a sharper cue
than the points the sensor keeps, in two ways:

- **Axis.** The image of a horizontal circle seen by a camera that looks down on it is a
  circle, and a band of dropped pixels of even width round it keeps its centre. A circle
  fitted to the ring's pixels (:func:`fit_rim_ring`) gives the rim's centre to about two
  millimetres, where the points of a mug seen from above (mostly its inside) can put the axis
  a centimetre or two off. :func:`posenet.tabletop.refine_on_pixels` moves a mug's axis there
  when the two disagree by ``ring_min_shift_m`` or more.
- **Detection.** A mug whose inside the network calls background is still there: its floor
  is a patch of depth near the table's height that no table pixel reaches, walled in by
  invalid pixels (:func:`floor_seeds`). :func:`posenet.recover.recover_top_down_mugs` fits
  the ring round each such floor that no detection holds and adds the mug.

Only for a camera that looks down on the table within ``ring_max_tilt_deg`` of its normal,
where the rim's image is close to a circle. Positions are in the camera frame (OpenCV),
metres; image coordinates are pixels (u right, v down). The settings are the ``ring_*``
fields of :class:`posenet.tabletop.TabletopPrior`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy import ndimage
from scipy.optimize import least_squares


class RingSettings(Protocol):
    """The settings read here (:class:`posenet.tabletop.TabletopPrior` has them all)."""

    ring_floor_height_m: float
    ring_floor_area_m2: tuple[float, float]
    ring_enclosed: float
    ring_default_height_m: float
    ring_height_range_m: tuple[float, float]


@dataclass(frozen=True)
class RimRing:
    """A circle fitted to a ring of invalid depth pixels: ``centre`` (2,) and ``radius``
    (pixels), and ``coverage``, the fraction of 36 azimuth sectors round it holding pixels
    within three loss scales of the circle."""

    centre: np.ndarray
    radius: float
    coverage: float


def looks_down(n: np.ndarray, max_tilt_deg: float, sight: np.ndarray | None = None) -> bool:
    """Whether the line of ``sight`` (3,), from the camera, lies within ``max_tilt_deg`` of
    the table normal ``n`` (pointing toward the camera); the optical axis (camera z) when
    ``sight`` is None. Never for ``max_tilt_deg`` 0."""
    if max_tilt_deg <= 0:
        return False
    sight = np.array([0.0, 0.0, 1.0]) if sight is None else np.asarray(sight, dtype=np.float64)
    sight = sight / max(float(np.linalg.norm(sight)), 1e-12)
    return float(-sight @ np.asarray(n)) >= math.cos(math.radians(max_tilt_deg))


def fit_rim_ring(depth: np.ndarray, centre: np.ndarray, radius: float, loss_px: float = 1.5,
                 passes: int = 3) -> RimRing | None:
    """The circle through the invalid pixels (depth 0) of ``depth`` (H, W) round ``centre``
    (2,) and ``radius`` (pixels), a first guess. Each of ``passes`` soft-L1 fits (scale
    ``loss_px``) takes the pixels between 0.55 and 1.5 radii of the last fit, so that the
    floor's edge, a handle and a neighbour's ring weigh little. None when fewer than 20
    pixels lie there."""
    v0, u0, v1, u1 = _window(depth.shape, centre, 2 * radius)
    vv, uu = np.nonzero(np.asarray(depth[v0:v1, u0:u1]) <= 0)
    q = np.stack([uu + u0, vv + v0], axis=1).astype(np.float64)
    p = np.array([centre[0], centre[1], radius], dtype=np.float64)

    def residuals(x: np.ndarray, pts: np.ndarray) -> np.ndarray:
        return np.linalg.norm(pts - x[:2], axis=1) - x[2]

    for _ in range(passes):
        dist = np.linalg.norm(q - p[:2], axis=1)
        near = q[(dist > 0.55 * p[2]) & (dist < 1.5 * p[2])]
        if len(near) < 20:
            return None
        p = least_squares(residuals, p, args=(near,), loss="soft_l1", f_scale=loss_px).x
        if not np.all(np.isfinite(p)) or p[2] <= 0:
            return None
    on = q[np.abs(residuals(p, q)) < 3 * loss_px]
    azimuth = np.arctan2(on[:, 1] - p[1], on[:, 0] - p[0])
    sectors = np.unique(((azimuth + math.pi) / (2 * math.pi) * 36).astype(np.int64) % 36)
    return RimRing(centre=p[:2].copy(), radius=float(p[2]), coverage=len(sectors) / 36)


def rim_axis(ring: RimRing, rim_height: float, K: np.ndarray, n: np.ndarray, d: float) -> tuple[np.ndarray, float]:
    """``(axis, rim_radius)``: the point (3,) on the table ``(n, d)`` under the centre of a rim
    ``rim_height`` metres above it whose image is ``ring`` (intrinsics ``K``), and the rim's
    radius (m, the ring's middle)."""
    ray = np.array([(ring.centre[0] - K[0, 2]) / K[0, 0], (ring.centre[1] - K[1, 2]) / K[1, 1], 1.0])
    rim_centre = (rim_height - d) / float(n @ ray) * ray
    return rim_centre - rim_height * n, ring.radius * float(rim_centre[2]) / float(K[0, 0])


def floor_seeds(depth: np.ndarray, heights: np.ndarray, K: np.ndarray, prior: RingSettings) -> list[tuple[np.ndarray, float]]:
    """``(centre, radius)`` (pixels) of each patch that may be a mug's floor seen from above:
    4-connected valid pixels less than ``ring_floor_height_m`` above the table (``heights``
    (H, W), m), clear of the image's edge, of ``ring_floor_area_m2`` metric area, and walled
    in: at least ``ring_enclosed`` of the pixels just round it invalid (the table itself is
    one large patch that reaches the edge; a bowl's floor is ringed by its valid inner wall)."""
    valid = depth > 0
    labels, count = ndimage.label(valid & (heights < prior.ring_floor_height_m))
    H, W = depth.shape
    lo, hi = prior.ring_floor_area_m2
    seeds = []
    for index, box in enumerate(ndimage.find_objects(labels), start=1):
        if box is None or box[0].start == 0 or box[1].start == 0 or box[0].stop == H or box[1].stop == W:
            continue
        rows = slice(max(box[0].start - 2, 0), box[0].stop + 2)  # a margin for the ring round it
        cols = slice(max(box[1].start - 2, 0), box[1].stop + 2)
        patch = labels[rows, cols] == index
        pixels = int(patch.sum())
        z = float(np.median(depth[rows, cols][patch]))
        if not lo <= pixels * (z / K[0, 0]) * (z / K[1, 1]) <= hi:
            continue
        rim = ndimage.binary_dilation(patch, iterations=2) & ~patch
        if float((~valid[rows, cols][rim]).mean()) < prior.ring_enclosed:
            continue
        vv, uu = np.nonzero(patch)
        seeds.append((np.array([uu.mean() + cols.start, vv.mean() + rows.start]), math.sqrt(pixels / math.pi)))
    return seeds


def ring_height(ring: RimRing, heights: np.ndarray, depth: np.ndarray, prior: RingSettings) -> float:
    """A recovered mug's height (m): the 0.98 quantile of the heights of the valid pixels
    inside its ring that stand ``ring_floor_height_m`` or more above the table (its rim and
    walls), ``ring_default_height_m`` when fewer than five do; clipped to ``ring_height_range_m``."""
    v0, u0, v1, u1 = _window(depth.shape, ring.centre, 1.05 * ring.radius)
    v, u = np.mgrid[v0:v1, u0:u1]
    inside = (u - ring.centre[0]) ** 2 + (v - ring.centre[1]) ** 2 < (1.05 * ring.radius) ** 2
    crop = heights[v0:v1, u0:u1]
    raised = crop[inside & (depth[v0:v1, u0:u1] > 0) & (crop >= prior.ring_floor_height_m)]
    h = float(np.quantile(raised, 0.98)) if len(raised) >= 5 else prior.ring_default_height_m
    return float(np.clip(h, *prior.ring_height_range_m))


def _window(shape: tuple[int, ...], centre: np.ndarray, half: float) -> tuple[int, int, int, int]:
    """``(v0, u0, v1, u1)``: the pixels within ``half`` of ``centre`` (u, v) along each image
    axis, clipped to an image of ``shape`` (H, W)."""
    H, W = shape[:2]
    return (max(int(centre[1] - half), 0), max(int(centre[0] - half), 0),
            min(int(centre[1] + half) + 1, H), min(int(centre[0] + half) + 1, W))
