"""The tabletop prior on voted boxes: objects stand upright on the table, and a mug's handle
is where its points are.

FFB6D-8OBB votes each box from its eight corners alone, so nothing ties a box to the table
it stands on: bottles lean by a few degrees, and a mug's yaw is what the training targets
gave it (``mug_yaw: view`` trains every mug with its handle away from the camera, because
at 160x120 the network cannot see which way the handle points). Objects of a tabletop
scene stand on the table (every scene of :mod:`data.scenes` does), which gives three
constraints that the camera-frame points of one sample already contain (steps 1-4, run by
:func:`posenet.voting.vote_poses` when ``VotingConfig.tabletop`` is set):

1. **Table plane.** RANSAC (:func:`data.sampling.fit_dominant_plane`) on the points the
   network labels background; its normal ``n`` is oriented toward the camera, heights
   ``h = n . p + d`` are metres above the table.
2. **Upright.** A box whose up axis (canonical y) lies within ``max_tilt_deg`` of ``n`` is
   turned by the smallest rotation taking its y to ``n``; one further off is left as voted
   (a lying object, or a plane that is not its support). The box is then set on the table:
   its height is the larger of the voted one and the ``height_quantile`` of its points'
   heights (a top the sensor saw cannot be below the box's top), its base on the plane.
3. **Body.** In the table plane, an upright object is a body of revolution (a bottle, a
   bowl, a can, a mug's body): one axis and, per height band (``body_bands``), a radius,
   fitted to the object's points (its own: those not deep inside another detection's box)
   by soft-L1 on the radial residual, then again on the points near the fit, so that a
   handle's or a neighbour's points drop out (``body_passes``, ``body_trim``). The widest
   band's radius sets the box's width (a bottle's body, not its neck). The sensor's depth
   rounds a silhouette off, so this radius runs short by a few millimetres and the surface
   sits a little in front of the truth: the radius is multiplied by the class's
   ``radius_gain`` and the axis moves away from the camera by ``axis_shift_gain`` times the
   radius added (both measured on the training scenes, see the attribute docs). A fit
   outside ``radius_range`` of the voted half-width is not used.
4. **Mug handle.** Points more than ``handle_margin`` beyond the body and within
   ``reach_factor`` times the handle's reach (the box's x extent minus its z extent, at
   least ``min_reach_ratio`` times the body radius, times ``reach_gain`` once) may be the
   handle's: the mug's own points and the points no
   detection holds (a thin handle is often called background). The azimuth window
   (``handle_window_deg``) holding the most of them, net of the points just beyond the
   reach in the same window (a touching neighbour goes on past the reach, a handle does
   not), sets the box's x axis if it holds ``handle_min_points``. Otherwise the handle is
   taken to be hidden behind the body: pointing away from the camera, as the training
   targets had it. The box spans the body and, along x, the handle.
5. **Pixels** (:func:`refine_on_pixels`, called by :class:`posenet.Predictor`, which has
   the depth image): steps 3 and 4 again on each detection's full-resolution pixels (at
   most ``body_max_points`` of them for the fit; ``dense_handle_min_points`` for a handle).
   A handle found there replaces the sample's answer. Where none is and the camera looks
   down on the mug, the handle is where the depth image shows no table round it
   (:mod:`posenet.free_space`): from above, a handle's thin top loses its depth. Seen from
   within ``ring_max_tilt_deg`` of the table normal, a mug's axis and radius come from the
   ring of dropped depth round its rim instead when the fit lies ``ring_min_shift_m`` or more
   from it (:func:`ring_body`, :mod:`posenet.rim_ring`): from above, the points are mostly
   the mug's inside, and a fit to them can miss the axis by a centimetre or two.

All positions are in the camera frame (OpenCV), metres. The prior changes only ``sRT`` and
``scales`` of a detection; its points, corners, score and centre vote stay as voted.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from data.conventions import CATEGORY_IDS, CATEGORY_NAMES, MUG_CLASS_ID
from data.rotations import plane_basis, rodrigues
from data.sampling import fit_dominant_plane
from posenet import rim_ring
from posenet.free_space import free_space_handle


@dataclass(frozen=True)
class TabletopPrior:
    """Settings of :func:`apply_tabletop_prior` (metres, degrees).

    Attributes:
        max_tilt_deg: boxes whose up axis is further than this from the table normal keep
            their voted rotation.
        min_table_points: fewest background points for a table plane (fewer: no prior).
        plane_inlier_m: RANSAC inlier distance of the plane.
        height_quantile: quantile of the points' heights above the table that bounds the
            box's height from below; None keeps the voted height.
        handle_margin: metres beyond the body circle where the handle's points begin.
        handle_min_points: fewest handle points (net of the points beyond its reach, see
            :func:`handle_direction`) that set a mug's yaw.
        dense_handle_min_points: the same for the search among full-resolution points
            (:func:`refine_on_pixels`).
        handle_window_deg: half-width of the azimuth window that gathers a handle's points.
        handle_heights: a handle's points lie between these fractions of the box's height
            above the table (clear of the base; from above, the handle's top is at the rim).
        reach_factor: the handle's points lie up to this many times the box's handle reach
            (x extent minus z extent) beyond the body (voted x extents run short).
        beyond_m: how far past the handle's reach points count against an azimuth.
        circle_loss_m: soft-L1 scale of the body fit (metres).
        radius_range: a fitted widest radius outside these factors of half the box's z
            extent is not used (the fit went astray).
        fit_body: fit each upright box's axis and width to its points (step 3).
        body_classes: the categories that are bodies of revolution (the others, a laptop or
            a camera, keep their voted width and axis).
        body_bands: equal height bands of the body fit, each with its own radius.
        body_min_band_points: fewest points of a band that gets a radius.
        body_passes: fits, each on the points within ``body_trim`` loss scales of the last.
        body_trim: see ``body_passes``.
        body_max_points: points of one body fit at most (an even stride over a depth image's).
        body_min_height_m: pixels less than this high above the table take no part in the
            body fit of the pixel pass (:func:`refine_on_pixels`): the table pixels that a
            detection is given beside its body (each pixel takes the detection of its
            nearest sampled point), and a mug's inside bottom seen from above, a disc that
            no circle fits.
        dense_min_points: fewest full-resolution pixels for step 5.
        radius_gain: (category name, factor) pairs: the fitted radius times the factor. The
            defaults are the median true / fitted width on 155 frames of the benchmark's
            training scenes (``configs/data/bench.yaml``, SimKinect depth at 640x480), whose
            silhouettes the simulated sensor rounds off, as ``python -m
            benchmarks.calibrate_tabletop`` measures them; a class not named gets 1. Other
            depth sensors need their own (1 for exact depth).
        axis_shift_gain: the axis moves away from the camera, in the table plane, by this
            many times the radius the gain added, times the in-plane part of the line of
            sight (a top-down view sees the whole rim: no shift). 2 was best on the same
            frames: the sensor's surface also lies a little in front of the truth.
        reach_gain: a mug's voted handle reach is multiplied by this once (voted x extents
            run short; the median true / voted reach on the same frames).
        min_reach_ratio: a mug's handle reaches at least this many times its body radius
            beyond the body (a box voted with x and z extents alike has no reach, and the
            handle search then looks nowhere). 0.3: with ``reach_factor`` 1.5 the search
            still covers the shortest handle of the procedural mugs (0.40 of the radius).
        free_space_max_tilt_deg: the pixel pass looks for a mug's handle in the free space
            around it (:mod:`posenet.free_space`) when its points show none and the camera
            sees the mug within this angle of the table normal; 0 never does. 25: every
            object of a top-down view; chosen on training frames (every 16th, all views:
            mug 5°5cm AP 55.8 -> 58.9, and 56.1 -> 62.0 on the top-down ones; 40 lowered it).
        free_space_heights: fractions of the body's height at which the handle's free space
            is probed (both must be free).
        free_space_tolerance_m: a probe is free where the depth seen through it lies this
            much beyond it.
        free_space_band_m: the band of dropped pixels round a depth edge, added to the search.
        free_space_step_m: the step outward from the axis.
        free_space_bins: azimuths probed.
        free_space_min_excess_m: the handle's azimuth reaches at least this much further
            than the median one.
        free_space_table_tolerance_m: a probe is free only where its pixel sees the table
            (its depth at most this much short of the table's there): the inside of a
            neighbouring mug lies beyond the probe too, and is not free.
        ring_max_tilt_deg: the rim-ring steps (:mod:`posenet.rim_ring`) run for a camera
            within this angle of the table normal; 0 never. 12: on every 16th training
            frame (all views) 25 lowered the mug 5°5cm AP (58.9 -> 54.4), 12 raised it
            (-> 61.5): further off, the rim's image is no circle.
        ring_min_shift_m: a detected mug's axis moves to its rim ring's when the two lie this
            far apart or more (and less than half a radius): closer, the point fit is as good.
        ring_min_coverage: fewest of 36 azimuth sectors round a ring that hold its pixels.
        ring_radius_gain: the body's radius is the ring's (its middle: the rim) times this.
        ring_recover: add the mugs whose floor and ring show and no detection holds
            (:func:`posenet.recover.recover_top_down_mugs`).
        ring_floor_height_m: a mug's floor seen from above lies less than this above the
            table (the procedural mugs' bases are 6-11 mm thick).
        ring_floor_area_m2: metric area of a floor patch (a mug's inside seen from above).
        ring_enclosed: fewest of the pixels just round a floor patch that are invalid.
        ring_radius_range_m: a recovered mug's radius lies in this range.
        ring_default_height_m: a recovered mug's height when its rim shows no valid pixels
            (the procedural mugs' median).
        ring_height_range_m: a recovered mug's height is clipped to this range.
        ring_reach_m: a recovered mug's handle reach beyond the body (the procedural mugs':
            22-33 mm from the mid-wall).
        ring_same_fraction: a detection whose axis lies within this many rim radii of a
            ring's already holds that mug.
        ring_score: the score of a recovered mug that replaces no detection.

        The ``ring_*`` defaults were chosen on the 80 top-down training frames of
        ``configs/data/bench.yaml`` (on them every floor patch whose ring fits was a mug).
    """

    max_tilt_deg: float = 30.0
    min_table_points: int = 50
    plane_inlier_m: float = 0.008
    height_quantile: float | None = 0.98
    handle_margin: float = 0.006
    handle_min_points: int = 3
    dense_handle_min_points: int = 10
    handle_window_deg: float = 20.0
    reach_factor: float = 1.5
    beyond_m: float = 0.02
    circle_loss_m: float = 0.003
    radius_range: tuple[float, float] = (0.5, 2.0)
    handle_heights: tuple[float, float] = (0.1, 1.02)
    fit_body: bool = True
    body_classes: tuple[str, ...] = ("bottle", "bowl", "can", "mug")
    body_bands: int = 6
    body_min_band_points: int = 4
    body_passes: int = 3
    body_trim: float = 2.0
    body_max_points: int = 800
    body_min_height_m: float = 0.015
    dense_min_points: int = 10
    radius_gain: tuple[tuple[str, float], ...] = (("bottle", 1.085), ("bowl", 1.066), ("can", 1.163), ("mug", 1.057))
    axis_shift_gain: float = 2.0
    reach_gain: float = 1.377
    min_reach_ratio: float = 0.3
    free_space_max_tilt_deg: float = 25.0
    free_space_heights: tuple[float, ...] = (0.5, 0.8)
    free_space_tolerance_m: float = 0.01
    free_space_band_m: float = 0.012
    free_space_step_m: float = 0.0015
    free_space_bins: int = 72
    free_space_min_excess_m: float = 0.008
    free_space_table_tolerance_m: float = 0.006
    ring_max_tilt_deg: float = 12.0
    ring_min_shift_m: float = 0.005
    ring_min_coverage: float = 0.75
    ring_radius_gain: float = 1.035
    ring_recover: bool = True
    ring_floor_height_m: float = 0.02
    ring_floor_area_m2: tuple[float, float] = (0.0008, 0.009)
    ring_enclosed: float = 0.6
    ring_radius_range_m: tuple[float, float] = (0.028, 0.058)
    ring_default_height_m: float = 0.097
    ring_height_range_m: tuple[float, float] = (0.07, 0.13)
    ring_reach_m: float = 0.028
    ring_same_fraction: float = 0.5
    ring_score: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 < self.max_tilt_deg <= 90.0:
            raise ValueError(f"TabletopPrior: max_tilt_deg must be in (0, 90], got {self.max_tilt_deg}")
        for name in ("plane_inlier_m", "handle_margin", "circle_loss_m", "beyond_m", "handle_window_deg", "body_trim",
                     "free_space_tolerance_m", "free_space_step_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TabletopPrior: {name} must be > 0, got {getattr(self, name)}")
        gains = self.radius_gain.items() if isinstance(self.radius_gain, Mapping) else self.radius_gain
        gains = tuple(sorted((str(name), float(g)) for name, g in gains))
        for name, g in gains:
            if name not in CATEGORY_IDS or not g > 0:
                raise ValueError(f"TabletopPrior: radius_gain needs category names and gains > 0, got {name!r}: {g}")
        object.__setattr__(self, "radius_gain", gains)
        object.__setattr__(self, "body_classes", tuple(str(c) for c in self.body_classes))
        unknown = [c for c in self.body_classes if c not in CATEGORY_IDS]
        if unknown:
            raise ValueError(f"TabletopPrior: body_classes must be category names, got {unknown}")
        object.__setattr__(self, "free_space_heights", tuple(float(v) for v in self.free_space_heights))
        if not self.free_space_heights or not all(0.0 < v <= 1.0 for v in self.free_space_heights):
            raise ValueError(f"TabletopPrior: free_space_heights must be fractions in (0, 1], got {self.free_space_heights}")
        if not 0.0 <= self.free_space_max_tilt_deg <= 90.0:
            raise ValueError(f"TabletopPrior: free_space_max_tilt_deg must be in [0, 90], got {self.free_space_max_tilt_deg}")
        if self.free_space_bins < 8:
            raise ValueError(f"TabletopPrior: free_space_bins must be >= 8, got {self.free_space_bins}")
        for name in ("ring_min_shift_m", "ring_radius_gain", "ring_floor_height_m", "ring_default_height_m",
                     "ring_reach_m", "free_space_table_tolerance_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TabletopPrior: {name} must be > 0, got {getattr(self, name)}")
        for name in ("ring_min_coverage", "ring_enclosed", "ring_same_fraction", "ring_score"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"TabletopPrior: {name} must be in [0, 1], got {getattr(self, name)}")
        if not 0.0 <= self.ring_max_tilt_deg <= 90.0:
            raise ValueError(f"TabletopPrior: ring_max_tilt_deg must be in [0, 90], got {self.ring_max_tilt_deg}")
        for name in ("ring_floor_area_m2", "ring_radius_range_m", "ring_height_range_m"):
            pair = tuple(float(v) for v in getattr(self, name))
            if len(pair) != 2 or not 0.0 < pair[0] < pair[1]:
                raise ValueError(f"TabletopPrior: {name} must be (lo, hi) with 0 < lo < hi, got {getattr(self, name)}")
            object.__setattr__(self, name, pair)
        for name in ("axis_shift_gain", "reach_gain", "body_min_height_m", "min_reach_ratio", "free_space_band_m",
                     "free_space_min_excess_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"TabletopPrior: {name} must be >= 0, got {getattr(self, name)}")
        for name in ("min_table_points", "handle_min_points", "dense_handle_min_points", "body_bands",
                     "body_min_band_points", "body_passes", "body_max_points", "dense_min_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"TabletopPrior: {name} must be >= 1, got {getattr(self, name)}")
        object.__setattr__(self, "radius_range", tuple(float(v) for v in self.radius_range))
        object.__setattr__(self, "handle_heights", tuple(float(v) for v in self.handle_heights))
        if len(self.handle_heights) != 2 or not 0.0 <= self.handle_heights[0] < self.handle_heights[1]:
            raise ValueError(f"TabletopPrior: handle_heights must be (lo, hi) with 0 <= lo < hi, got {self.handle_heights}")
        lo, hi = self.radius_range
        if not 0.0 < lo <= 1.0 <= hi:
            raise ValueError(f"TabletopPrior: radius_range must be (lo, hi) with 0 < lo <= 1 <= hi, got {self.radius_range}")
        q = self.height_quantile
        if q is not None and not 0.0 < q <= 1.0:
            raise ValueError(f"TabletopPrior: height_quantile must be in (0, 1] or None, got {q}")

    def fits_body(self, class_id: int) -> bool:
        """Whether the body fit (step 3) applies to a class id."""
        return self.fit_body and CATEGORY_NAMES.get(int(class_id), "") in self.body_classes

    def gain_of(self, class_id: int) -> float:
        """The ``radius_gain`` of a class id (1 for a class it does not name)."""
        return dict(self.radius_gain).get(CATEGORY_NAMES.get(int(class_id), ""), 1.0)


def rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b`` (3x3)."""
    axis = np.cross(a, b)
    sin = float(np.linalg.norm(axis))
    cos = float(np.clip(a @ b, -1.0, 1.0))
    if sin < 1e-12:
        if cos > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return rodrigues(perp / np.linalg.norm(perp), -1.0, 0.0)
    return rodrigues(axis / sin, cos, sin)


def table_plane(xyz: np.ndarray, labels: np.ndarray, prior: TabletopPrior,
                seed: int = 0) -> tuple[np.ndarray, float] | None:
    """``(n, d)`` of the table under a sample's points: ``xyz`` (N, 3) camera frame,
    ``labels`` (N,) classes (0 background); ``n`` toward the camera. None when the
    background holds fewer than ``min_table_points`` points or no plane is found."""
    background = np.asarray(xyz, dtype=np.float64)[np.asarray(labels) == 0]
    if len(background) < prior.min_table_points:
        return None
    return fit_dominant_plane(background, np.random.default_rng(seed), inlier_distance=prior.plane_inlier_m)


def band_indices(heights: np.ndarray, height: float, bands: int) -> np.ndarray:
    """(M,) index of the height band (of ``bands`` equal ones over ``[0, height]``) of each height."""
    return np.clip((np.asarray(heights) / max(height, 1e-9) * bands).astype(np.int64), 0, bands - 1)


def body_fit(q: np.ndarray, band: np.ndarray, radius: float, start: np.ndarray,
             prior: TabletopPrior) -> tuple[np.ndarray, float] | None:
    """Axis (2,) and widest radius (m) of a body of revolution through the 2D points ``q``
    (M, 2, in the table plane) of height bands ``band`` (M,): one centre, one radius per band
    holding ``body_min_band_points`` (a bottle's neck, a tapered mug), soft-L1 on the radial
    residual from ``start`` and ``radius``; ``body_passes`` fits, each on the points within
    ``body_trim`` loss scales of the last (a handle's and a neighbour's points drop out). None when no
    band holds enough points, or the widest radius is not within ``radius_range`` of
    ``radius`` (the fit went astray: the box keeps its width)."""
    counts = np.bincount(band, minlength=prior.body_bands)
    used = np.flatnonzero(counts >= prior.body_min_band_points)
    if used.size == 0:
        return None
    slot = np.full(prior.body_bands, -1)
    slot[used] = np.arange(used.size)
    keep = slot[band] >= 0
    q, k = q[keep], slot[band[keep]]
    p = np.concatenate([np.asarray(start, dtype=np.float64), np.full(used.size, radius)])

    def residuals(p: np.ndarray, q: np.ndarray, k: np.ndarray) -> np.ndarray:
        return np.linalg.norm(q - p[:2], axis=1) - np.abs(p[2:][k])

    for _ in range(prior.body_passes):  # each pass on the points near the last fit only
        fit = least_squares(residuals, p, args=(q, k), loss="soft_l1", f_scale=prior.circle_loss_m, max_nfev=100)
        if not np.all(np.isfinite(fit.x)):
            return None
        p = fit.x
        near = np.abs(residuals(p, q, k)) < prior.body_trim * prior.circle_loss_m
        if np.bincount(k[near], minlength=used.size).min() < 2:
            break
        q, k = q[near], k[near]
    widest = float(np.abs(p[2:]).max())
    lo, hi = prior.radius_range
    if not lo * radius <= widest <= hi * radius:
        return None
    return p[:2], widest


def handle_direction(offset: np.ndarray, radius: float, reach: float, prior: TabletopPrior) -> np.ndarray | None:
    """Unit 2D direction from the body axis to the handle, or None when no azimuth holds
    ``handle_min_points`` more handle points than points beyond the handle's reach.

    ``offset`` (M, 2) are the points that may show the handle (at its heights), relative to
    the body axis in the table plane. The handle's points lie between ``radius +
    handle_margin`` and ``reach_factor * reach`` further out; a neighbour that touches the
    mug can lend points there too, but the neighbour goes on beyond the reach, so points
    from ``handle_margin`` to ``handle_margin + beyond_m`` past it, in the same azimuth,
    count against that azimuth.
    """
    dist = np.linalg.norm(offset, axis=1)
    inner = radius + prior.handle_margin
    outer = inner + prior.reach_factor * reach
    handle = (dist > inner) & (dist < outer)
    if int(handle.sum()) < prior.handle_min_points:
        return None
    beyond = (dist >= outer + prior.handle_margin) & (dist < outer + prior.handle_margin + prior.beyond_m)
    az = np.arctan2(offset[:, 1], offset[:, 0])
    az_handle, az_beyond = az[handle], az[beyond]
    window = math.radians(prior.handle_window_deg)

    def within(angles: np.ndarray, a: float) -> np.ndarray:
        return np.abs(np.angle(np.exp(1j * (angles - a)))) <= window

    support = [int(within(az_handle, a).sum()) - int(within(az_beyond, a).sum()) for a in az_handle]
    best = int(np.argmax(support))
    if support[best] < prior.handle_min_points:
        return None
    chosen = offset[handle][within(az_handle, float(az_handle[best]))]
    mean = (chosen / np.linalg.norm(chosen, axis=1, keepdims=True)).mean(0)
    return mean / max(float(np.linalg.norm(mean)), 1e-12)


def upright_box(sRT: np.ndarray, scales: np.ndarray, points: np.ndarray, n: np.ndarray, d: float,
                prior: TabletopPrior) -> tuple[np.ndarray, np.ndarray] | None:
    """``(sRT, scales)`` of a box (NOCS form) turned upright and set on the table ``(n, d)``,
    its height bounded below by its ``points`` (M, 3); None when it leans more than
    ``max_tilt_deg`` (left as voted)."""
    s = float(np.linalg.norm(sRT[:3, 0]))
    R = sRT[:3, :3] / s
    if R[:, 1] @ n < math.cos(math.radians(prior.max_tilt_deg)):
        return None
    R_up = rotation_taking(R[:, 1], n) @ R
    extents = s * np.asarray(scales, dtype=np.float64)
    if prior.height_quantile is not None and len(points):
        top = float(np.quantile(points @ n + d, prior.height_quantile))
        extents[1] = max(extents[1], top)
    t = sRT[:3, 3]
    t_up = t - (n @ t + d) * n + 0.5 * extents[1] * n
    return box_matrix(R_up, t_up, extents)


def box_matrix(R: np.ndarray, centre: np.ndarray, extents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(sRT, scales)`` (NOCS form) of the box of rotation ``R``, ``centre`` and metric ``extents``."""
    s = float(np.linalg.norm(extents))
    out = np.eye(4)
    out[:3, :3] = s * R
    out[:3, 3] = centre
    return out, np.asarray(extents, dtype=np.float64) / s


@dataclass(frozen=True)
class Body:
    """An upright box seen as a body of revolution: ``axis`` (3,) a point of its axis on the
    table (camera frame, m), ``radius`` (m) its widest, ``reach`` (m) a mug handle's beyond
    the body (0 for the other classes), with the box's rotation ``R`` (y the table normal),
    height (m) and class."""

    axis: np.ndarray
    radius: float
    reach: float
    R: np.ndarray
    height: float
    class_id: int

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """``(sRT, scales)``: the box spans the body and, along x, the handle."""
        extents = np.array([2 * self.radius + self.reach, self.height, 2 * self.radius])
        centre = self.axis + 0.5 * self.height * self.R[:, 1] + 0.5 * self.reach * self.R[:, 0]
        return box_matrix(self.R, centre, extents)


def body_of(sRT: np.ndarray, scales: np.ndarray, class_id: int) -> Body:
    """The :class:`Body` of an upright box as it stands (a mug's body on the side away from x)."""
    s = float(np.linalg.norm(sRT[:3, 0]))
    R, t = sRT[:3, :3] / s, sRT[:3, 3]
    extents = s * np.asarray(scales, dtype=np.float64)
    reach = max(extents[0] - extents[2], 0.0) if class_id == MUG_CLASS_ID else 0.0
    axis = t - 0.5 * extents[1] * R[:, 1] - 0.5 * reach * R[:, 0]
    return Body(axis=axis, radius=0.5 * float(extents[2]), reach=reach, R=R, height=float(extents[1]),
                class_id=int(class_id))


def with_min_reach(body: Body, prior: TabletopPrior) -> Body:
    """A mug's ``body`` with its handle reach raised to ``min_reach_ratio`` times its radius
    (the body stays where it is; other classes are returned as they are)."""
    if body.class_id != MUG_CLASS_ID:
        return body
    return replace(body, reach=max(body.reach, prior.min_reach_ratio * body.radius))


def fitted_body(body: Body, points: np.ndarray, prior: TabletopPrior) -> Body | None:
    """``body`` with its axis and radius fitted to its ``points`` (M, 3) (:func:`body_fit`),
    where the sensor's points lie; None when no band holds enough points or the fit goes
    astray. :func:`sensor_corrected` turns it into the object's."""
    n = body.R[:, 1]
    if len(points) < prior.body_min_band_points:
        return None
    points = points[:: -(-len(points) // prior.body_max_points)]  # an even stride: a depth image's thousands
    u, w = plane_basis(n)
    rel = points - body.axis
    q = np.stack([rel @ u, rel @ w], axis=1)
    fit = body_fit(q, band_indices(rel @ n, body.height, prior.body_bands), body.radius, np.zeros(2), prior)
    if fit is None:
        return None
    centre, fitted = fit
    return replace(body, axis=body.axis + centre[0] * u + centre[1] * w, radius=fitted)


def sensor_corrected(body: Body, prior: TabletopPrior) -> Body:
    """A fitted ``body`` corrected for the sensor (step 3): the depth rounds the silhouette
    off, so the fitted radius runs short; it is multiplied by the class's ``radius_gain``,
    and the axis moves away from the camera, in the table plane, by ``axis_shift_gain``
    times the radius added, scaled by how much of the line of sight lies in the plane (a
    top-down view sees the whole rim and needs no shift)."""
    n = body.R[:, 1]
    radius = body.radius * prior.gain_of(body.class_id)
    sight = body.axis / max(float(np.linalg.norm(body.axis)), 1e-12)
    axis = body.axis + prior.axis_shift_gain * (radius - body.radius) * (sight - (sight @ n) * n)
    return replace(body, axis=axis, radius=radius)


def ring_body(body: Body, table: np.ndarray, depth: np.ndarray, K: np.ndarray, prior: TabletopPrior) -> Body | None:
    """A mug's ``body`` with the axis and radius of its rim ring (:mod:`posenet.rim_ring`),
    seen within ``ring_max_tilt_deg`` of the table normal; None when the ring does not
    fit (``ring_min_coverage``) or lies less than ``ring_min_shift_m`` or more than half a
    radius from the body's axis. ``table`` (4,) is ``(n, d)``; ``depth`` (H, W) metres, 0
    invalid; ``K`` its intrinsics. The ring's is the object's radius (times
    ``ring_radius_gain``): no sensor correction follows."""
    n, d = body.R[:, 1], float(table[3])
    if not rim_ring.looks_down(n, prior.ring_max_tilt_deg, sight=body.axis):
        return None
    rim = body.axis + body.height * n
    centre = np.array([K[0, 0] * rim[0] / rim[2] + K[0, 2], K[1, 1] * rim[1] / rim[2] + K[1, 2]])
    ring = rim_ring.fit_rim_ring(depth, centre, K[0, 0] * body.radius / rim[2])
    if ring is None or ring.coverage < prior.ring_min_coverage:
        return None
    axis, radius = rim_ring.rim_axis(ring, body.height, K, n, d)
    if not prior.ring_min_shift_m <= float(np.linalg.norm(axis - body.axis)) < 0.5 * body.radius:
        return None
    return replace(body, axis=axis, radius=radius * prior.ring_radius_gain)


def turned_to_handle(body: Body, points: np.ndarray, loose: np.ndarray, prior: TabletopPrior) -> tuple[Body, bool]:
    """A mug's ``body`` turned about its axis so that x points at the handle found among its
    ``points`` (M, 3) and ``loose`` (K, 3) (the sample's points no detection holds: a thin
    handle is often called background), or away from the camera when none is found; returns
    ``(body, found)``. Only points at the handle's heights count (clear of base and rim)."""
    n = body.R[:, 1]
    u, w = plane_basis(n)
    candidates = np.vstack([points, loose])
    h = (candidates - body.axis) @ n
    candidates = candidates[(h > prior.handle_heights[0] * body.height) & (h < prior.handle_heights[1] * body.height)]
    rel = candidates - body.axis
    along = handle_direction(np.stack([rel @ u, rel @ w], axis=1), body.radius, body.reach, prior)
    found = along is not None
    if found:
        direction = along[0] * u + along[1] * w
    else:  # hidden: behind the body, as seen from the camera (the origin)
        direction = body.axis - (body.axis @ n) * n
    if np.linalg.norm(direction) < 1e-9:
        return body, False
    return turned_toward(body, direction), found


def turned_toward(body: Body, direction: np.ndarray) -> Body:
    """``body`` turned about its axis so that x points along ``direction`` (3,) projected on
    the table plane (unchanged when that projection vanishes)."""
    n = body.R[:, 1]
    x = np.asarray(direction, dtype=np.float64) - (np.asarray(direction) @ n) * n
    norm = float(np.linalg.norm(x))
    if norm < 1e-9:
        return body
    x /= norm
    return replace(body, R=np.stack([x, n, np.cross(x, n)], axis=1))


def inside_any_box(points: np.ndarray, boxes: Sequence, margin: float) -> np.ndarray:
    """(M,) bool: ``points`` (M, 3) inside any of the voted ``boxes`` (objects with ``sRT``
    and ``scales``), each grown by ``margin`` metres on every side."""
    inside = np.zeros(len(points), dtype=bool)
    for box in boxes:
        s = float(np.linalg.norm(box.sRT[:3, 0]))
        local = (points - box.sRT[:3, 3]) @ (box.sRT[:3, :3] / s)
        inside |= np.all(np.abs(local) <= 0.5 * s * np.asarray(box.scales) + margin, axis=1)
    return inside


def apply_tabletop_prior(instances: Sequence, xyz: np.ndarray, labels: np.ndarray,
                         prior: TabletopPrior) -> list:
    """The detections of one sample with the prior applied (new objects; the inputs are
    not modified): ``instances`` are :class:`~posenet.voting.VotedInstance`, ``xyz`` (N, 3)
    the sample's points (camera frame, metres), ``labels`` (N,) the classes the voting
    used. Without a table plane the detections are returned as they are; a box set on the
    table carries the plane as ``table``."""
    xyz = np.asarray(xyz, dtype=np.float64)
    plane = table_plane(xyz, labels, prior)
    if plane is None:
        return list(instances)
    n, d = plane
    loose = np.ones(len(xyz), dtype=bool)
    for inst in instances:
        loose[inst.point_indices] = False
    out = []
    for inst in instances:
        points = xyz[inst.point_indices]
        up = upright_box(inst.sRT, inst.scales, points, n, d, prior)
        if up is None:
            out.append(inst)
            continue
        body = with_min_reach(body_of(*up, inst.class_id), prior)
        body = replace(body, reach=prior.reach_gain * body.reach)
        own = points[~inside_any_box(points, [o for o in instances if o is not inst], -prior.handle_margin)]
        fitted = fitted_body(body, own, prior) if prior.fits_body(inst.class_id) else None
        if fitted is not None:
            body = fitted
        if inst.class_id == MUG_CLASS_ID:
            body, _ = turned_to_handle(body, own, xyz[loose], prior)
        if fitted is not None:
            body = sensor_corrected(body, prior)
        sRT, scales = body.box()
        out.append(replace(inst, sRT=sRT, scales=scales, table=np.array([*n, d])))
    return out


def refine_on_pixels(instances: Sequence, pixel_points: Sequence[np.ndarray], prior: TabletopPrior,
                     depth: np.ndarray | None = None, intrinsics: np.ndarray | None = None) -> list:
    """The body fit and the handle search of :func:`apply_tabletop_prior` again, on each
    detection's pixels of the depth image.

    The network's point sample holds a few dozen points of a small object and one or two of
    a handle that shows only a sliver (a handle counts as visible from 30 pixels at
    640x480); the depth image holds all of them. ``pixel_points[k]`` (P_k, 3), camera
    frame, metres, are the back-projected pixels that the predictor gives detection ``k``
    (each pixel takes the detection of its nearest sampled point,
    :func:`posenet.pixels.propagate_labels`), so that a neighbour's pixels and the
    depth's flying pixels at silhouettes stay out. A detection that the prior set on the
    table (``table`` not None) with ``dense_min_points`` pixels is fitted again, on its
    pixels ``body_min_height_m`` or more above the table (the sensor correction applies to
    the new fit, once; the handle's reach is kept); a mug seen from above takes the axis of
    the ring of dropped depth round its rim where the fit strays from it (:func:`ring_body`;
    then no sensor correction); a mug is turned to a handle found with
    ``dense_handle_min_points``, or, where none is and the camera
    looks down on it, to the handle that the free space round it shows in ``depth`` (H, W,
    metres, 0 invalid; ``intrinsics`` its 3x3 matrix), :func:`posenet.free_space.free_space_handle`.
    Any other detection is returned as it is.
    """
    if len(pixel_points) != len(instances):
        raise ValueError(f"refine_on_pixels: {len(pixel_points)} point sets for {len(instances)} detections")
    if depth is not None and intrinsics is None:
        raise ValueError("refine_on_pixels: a depth image needs its intrinsics")
    dense = replace(prior, handle_min_points=prior.dense_handle_min_points)
    out = []
    for k, (inst, pts) in enumerate(zip(instances, pixel_points, strict=True)):
        if inst.table is None or len(pts) < prior.dense_min_points:
            out.append(inst)
            continue
        pts = np.asarray(pts, dtype=np.float64)
        pts = pts[~inside_any_box(pts, [o for j, o in enumerate(instances) if j != k], -prior.handle_margin)]
        body = with_min_reach(body_of(inst.sRT, inst.scales, inst.class_id), prior)
        fitted = None
        if prior.fits_body(inst.class_id):
            raised = pts[(pts - body.axis) @ body.R[:, 1] >= prior.body_min_height_m]
            fitted = fitted_body(body, raised, dense)
        if fitted is not None:
            body = fitted
        ringed = None
        if inst.class_id == MUG_CLASS_ID and depth is not None:
            ringed = ring_body(body, inst.table, depth, intrinsics, prior)
            if ringed is not None:
                body = ringed
        found = False
        if inst.class_id == MUG_CLASS_ID:
            turned, found = turned_to_handle(body, pts, np.zeros((0, 3)), dense)
            if found:
                body = turned
        if fitted is not None and ringed is None:
            body = sensor_corrected(body, prior)
        if inst.class_id == MUG_CLASS_ID and not found and depth is not None and prior.free_space_max_tilt_deg > 0:
            direction = free_space_handle(body, depth, intrinsics, prior)
            if direction is not None:
                body = turned_toward(body, direction)
        sRT, scales = body.box()
        out.append(replace(inst, sRT=sRT, scales=scales))
    return out
