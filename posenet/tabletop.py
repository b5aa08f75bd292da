"""The tabletop prior on voted boxes: objects stand upright on the table, and a mug's handle
is where its points are.

FFB6D-8OBB votes each box from its eight corners alone, so nothing ties a box to the table
it stands on: bottles lean by a few degrees, and a mug's yaw is what the training targets
gave it (``mug_yaw: view`` trains every mug with its handle away from the camera, because
at 160x120 the network cannot see which way the handle points). Objects of a tabletop
scene stand on the table (every scene of :mod:`data.scenes` does), which gives three
constraints that the camera-frame points of one sample already contain (steps 1-3, run by
:func:`posenet.voting.vote_poses` when ``VotingConfig.tabletop`` is set):

1. **Table plane.** RANSAC (:func:`data.sampling.fit_dominant_plane`) on the points the
   network labels background; its normal ``n`` is oriented toward the camera, heights
   ``h = n . p + d`` are metres above the table.
2. **Upright.** A box whose up axis (canonical y) lies within ``max_tilt_deg`` of ``n`` is
   turned by the smallest rotation taking its y to ``n``; one further off is left as voted
   (a lying object, or a plane that is not its support). The box is then set on the table:
   its height is the larger of the voted one and the ``height_quantile`` of its points'
   heights (a top the sensor saw cannot be below the box's top), its base on the plane.
3. **Mug handle.** In the table plane, the body of a mug is a circle whose centre and
   radius (within ``radius_range`` of half the box's z extent, the extent across the
   handle; never below that half) are fitted to the mug's points (soft-L1, then once more
   on the points near the first circle, so the handle's points are outliers). Points more
   than ``handle_margin`` beyond the circle and within ``reach_factor`` times the handle's
   reach (the box's x extent minus its z extent) may be the handle's: the mug's own points
   (those not deep inside another detection's box) and the points no detection holds (a
   thin handle is often called background). The azimuth window (``handle_window_deg``)
   holding the most of them, net of the points just beyond the reach in the same window
   (a touching neighbour goes on past the reach, a handle does not), sets the box's x
   axis if it holds ``handle_min_points``. Otherwise the handle is taken to be hidden
   behind the body: pointing away from the camera, as the training targets had it. Either
   way the box centre is the body axis moved half the handle's reach toward the handle
   (the box spans the body and the handle).
4. **Full resolution** (:func:`refine_mug_handles`, called by :class:`posenet.Predictor`,
   which has the depth image): the same search on the detection's full-resolution pixels,
   with ``dense_handle_min_points``; a handle found there replaces the sample's answer.

All positions are in the camera frame (OpenCV), metres. The prior changes only ``sRT`` and
``scales`` of a detection; its points, corners, score and centre vote stay as voted.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from data.conventions import MUG_CLASS_ID
from data.rotations import rodrigues
from data.sampling import fit_dominant_plane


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
            (:func:`refine_mug_handles`).
        handle_window_deg: half-width of the azimuth window that gathers a handle's points.
        reach_factor: the handle's points lie up to this many times the box's handle reach
            (x extent minus z extent) beyond the body (voted x extents run short).
        beyond_m: how far past the handle's reach points count against an azimuth.
        circle_loss_m: soft-L1 scale of the body-circle fit.
        radius_range: bounds of the fitted body radius, as factors of half the box's z extent.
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
    radius_range: tuple[float, float] = (0.8, 1.25)

    def __post_init__(self) -> None:
        if not 0.0 < self.max_tilt_deg <= 90.0:
            raise ValueError(f"TabletopPrior: max_tilt_deg must be in (0, 90], got {self.max_tilt_deg}")
        for name in ("plane_inlier_m", "handle_margin", "circle_loss_m", "beyond_m", "handle_window_deg"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TabletopPrior: {name} must be > 0, got {getattr(self, name)}")
        for name in ("min_table_points", "handle_min_points", "dense_handle_min_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"TabletopPrior: {name} must be >= 1, got {getattr(self, name)}")
        object.__setattr__(self, "radius_range", tuple(float(v) for v in self.radius_range))
        lo, hi = self.radius_range
        if not 0.0 < lo <= 1.0 <= hi:
            raise ValueError(f"TabletopPrior: radius_range must be (lo, hi) with 0 < lo <= 1 <= hi, got {self.radius_range}")
        q = self.height_quantile
        if q is not None and not 0.0 < q <= 1.0:
            raise ValueError(f"TabletopPrior: height_quantile must be in (0, 1] or None, got {q}")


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


def plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``u``, ``w`` spanning the plane of normal ``n``, ``u x w = n``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, n)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def _radial_residuals(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Distances of the 2D points ``q`` (M, 2) from the circle ``p = (cx, cy, r)``."""
    return np.linalg.norm(q - p[:2], axis=1) - p[2]


def body_circle(q: np.ndarray, radius: float, start: np.ndarray, prior: TabletopPrior) -> tuple[np.ndarray, float]:
    """Centre (2,) and radius of the circle through the 2D points ``q`` (M, 2): soft-L1 on
    the radial residual, from ``start`` and ``radius``, the radius kept within
    ``radius_range`` of ``radius``; refitted once on the points within three loss scales
    of the first circle (the handle's and a neighbour's points left out)."""
    lo, hi = prior.radius_range
    bounds = ([-np.inf, -np.inf, lo * radius], [np.inf, np.inf, hi * radius])
    p = np.array([*start, radius], dtype=np.float64)
    for _ in range(2):  # the second pass on the points near the first circle only
        fit = least_squares(_radial_residuals, p, args=(q,), bounds=bounds, loss="soft_l1",
                            f_scale=prior.circle_loss_m, max_nfev=100)
        if not np.all(np.isfinite(fit.x)):
            return np.asarray(start, dtype=np.float64), radius
        p = fit.x
        near = np.abs(np.linalg.norm(q - p[:2], axis=1) - p[2]) < 3.0 * prior.circle_loss_m
        if near.sum() < 3:
            break
        q = q[near]
    return p[:2], float(p[2])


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
    s_new = float(np.linalg.norm(extents))
    out = np.eye(4)
    out[:3, :3] = s_new * R_up
    out[:3, 3] = t_up
    return out, extents / s_new


def mug_handle_box(sRT: np.ndarray, scales: np.ndarray, points: np.ndarray, loose: np.ndarray, n: np.ndarray,
                   d: float, prior: TabletopPrior) -> tuple[np.ndarray, bool]:
    """An upright mug box (``sRT`` whose y is ``n``) turned about ``n`` so that its x axis
    points at the handle, or away from the camera when none is found; returns ``(sRT,
    found)``, extents kept. The body circle is fitted to the mug's ``points`` (M, 3); the
    handle is looked for among them and among ``loose`` (K, 3), the sample's points that
    no detection holds (a thin handle's points are often classified as background or left
    out by the clustering)."""
    s = float(np.linalg.norm(sRT[:3, 0]))
    R, t = sRT[:3, :3] / s, sRT[:3, 3]
    extents = s * np.asarray(scales, dtype=np.float64)
    radius = 0.5 * extents[2]
    reach = max(extents[0] - extents[2], 0.0)
    u, w = plane_basis(n)
    q = np.stack([(points - t) @ u, (points - t) @ w], axis=1)
    heights = points @ n + d
    x_now = np.array([R[:, 0] @ u, R[:, 0] @ w])
    x_now /= max(np.linalg.norm(x_now), 1e-12)
    centre = -0.5 * reach * x_now
    if len(q) >= 3:
        centre, fitted = body_circle(q, radius, centre, prior)
        radius = max(radius, fitted)  # a circle fitted too small takes the body's own points for a handle

    def band(h: np.ndarray) -> np.ndarray:  # the handle's heights: clear of the base and the rim
        return (h > 0.1 * extents[1]) & (h < 0.95 * extents[1])

    loose = loose[band(loose @ n + d)]
    q_loose = np.stack([(loose - t) @ u, (loose - t) @ w], axis=1)
    along = handle_direction(np.vstack([q[band(heights)], q_loose]) - centre, radius, reach, prior)
    axis_point = t + centre[0] * u + centre[1] * w
    found = along is not None
    if found:
        direction = along[0] * u + along[1] * w
    else:  # hidden: behind the body, as seen from the camera (the origin)
        direction = axis_point - (axis_point @ n) * n
    norm = np.linalg.norm(direction)
    if norm < 1e-9:
        return sRT, False
    x = direction / norm
    R_new = np.stack([x, n, np.cross(x, n)], axis=1)
    out = np.eye(4)
    out[:3, :3] = s * R_new
    out[:3, 3] = axis_point + 0.5 * reach * x
    return out, found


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
    used. Without a table plane the detections are returned as they are."""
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
        sRT, scales = up
        if inst.class_id == MUG_CLASS_ID:
            own = ~inside_any_box(points, [o for o in instances if o is not inst], -prior.handle_margin)
            sRT, _ = mug_handle_box(sRT, scales, points[own], xyz[loose], n, d, prior)
        out.append(replace(inst, sRT=sRT, scales=scales))
    return out


def refine_mug_handles(instances: Sequence, dense_points: Sequence[np.ndarray], prior: TabletopPrior) -> list:
    """The handle search of :func:`mug_handle_box` again, on each mug's full-resolution points.

    The network's point sample holds one or two points of a handle that shows only a sliver
    (a handle counts as visible from 30 pixels at 640x480); the depth image holds all of
    them. ``dense_points[k]`` (P_k, 3), camera frame, metres, are the back-projected pixels
    that the predictor gives detection ``k`` (each pixel takes the detection of its nearest
    sampled point, :func:`posenet.predictor.propagate_labels`), so that a neighbour's pixels
    and the depth's flying pixels at silhouettes stay out. A mug (as
    :func:`apply_tabletop_prior` left it: upright, its y axis the table normal and its base
    on the table) whose handle is found among them with ``dense_handle_min_points`` is
    turned to it; any other detection is returned as it is.
    """
    if len(dense_points) != len(instances):
        raise ValueError(f"refine_mug_handles: {len(dense_points)} point sets for {len(instances)} detections")
    dense = replace(prior, handle_min_points=prior.dense_handle_min_points)
    out = []
    for inst, pts in zip(instances, dense_points, strict=True):
        if inst.class_id != MUG_CLASS_ID or len(pts) < dense.handle_min_points:
            out.append(inst)
            continue
        s = float(np.linalg.norm(inst.sRT[:3, 0]))
        n = inst.sRT[:3, 1] / s
        d = 0.5 * s * float(inst.scales[1]) - float(n @ inst.sRT[:3, 3])  # the base on the table
        sRT, found = mug_handle_box(inst.sRT, inst.scales, np.asarray(pts, dtype=np.float64), np.zeros((0, 3)),
                                    n, d, dense)
        out.append(replace(inst, sRT=sRT) if found else inst)
    return out
