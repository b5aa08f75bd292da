"""Analytic convex decomposition of the procedural shapes, for PhysX collision.

The generators know their structure, so instead of a generic decomposition (CoACD takes
seconds per model) the solid is cut along it:

* A surface of revolution is described by *rungs*: pairs of profile points (outer, inner)
  across the material, e.g. across a bowl's wall. Consecutive rungs are grouped greedily
  into bands whose 2-D convex hull stays within ``tol`` of the band (so a curved wall
  becomes a few nearly-convex bands). A band touching the axis (a base disc, a solid bottle
  section) is revolved into one hull; any other band is cut into angular wedges, so that a
  bowl's or a mug's cavity stays empty.
* A swept tube (a mug handle) becomes a chain of hulls over short runs of its sections,
  which keeps the hole through the handle open.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError


def _segment_distance(points: np.ndarray, seg_a: np.ndarray, seg_b: np.ndarray) -> np.ndarray:
    """(P,) distance of 2-D points to the nearest of the segments ``seg_a[i]``-``seg_b[i]``."""
    d = seg_b - seg_a
    L2 = np.maximum(np.sum(d * d, axis=1), 1e-30)
    rel = points[:, None, :] - seg_a[None, :, :]
    t = np.clip(np.sum(rel * d[None], axis=2) / L2[None], 0.0, 1.0)
    closest = seg_a[None] + t[..., None] * d[None]
    return np.min(np.linalg.norm(points[:, None, :] - closest, axis=2), axis=1)


def hull_excess_2d(polygon: np.ndarray, step: float = 1e-3, mirror: bool = False) -> float:
    """How far (metres) the 2-D convex hull of ``polygon`` (N, 2) reaches beyond it.

    The hull boundary is sampled every ``step``; each sample's distance to the polygon's
    boundary is the local excess (hull boundary points are on or outside the polygon).
    ``mirror``: measure the section through the axis of the revolved piece instead, i.e.
    ``polygon`` together with its mirror image ``(-r, y)``: a piece touching the axis is
    revolved into one hull, whose section is the hull of both halves (a ring at the top of
    a bowl's base band spans a disc across the cavity).
    """
    poly = np.asarray(polygon, dtype=np.float64)
    pts = np.vstack([poly, poly * [-1.0, 1.0]]) if mirror else poly
    try:
        hull = ConvexHull(pts)
    except QhullError:  # degenerate (collinear) band: it is its own hull
        return 0.0
    hv = pts[hull.vertices]
    a, b = hv, np.roll(hv, -1, axis=0)
    samples = []
    for p, q in zip(a, b, strict=True):
        n = max(2, int(math.ceil(np.linalg.norm(q - p) / step)) + 1)
        samples.append(p + np.linspace(0.0, 1.0, n)[:, None] * (q - p))
    samples = np.concatenate(samples)
    seg_a, seg_b = poly, np.roll(poly, -1, axis=0)
    if mirror:  # edges of both halves; the shared axis edge is interior, which cannot shrink a distance
        seg_a, seg_b = np.vstack([seg_a, seg_a * [-1.0, 1.0]]), np.vstack([seg_b, seg_b * [-1.0, 1.0]])
    return float(np.max(_segment_distance(samples, seg_a, seg_b)))


def band_polygon(outer: np.ndarray, inner: np.ndarray, i: int, j: int) -> np.ndarray:
    """2-D polygon of the material between rungs ``i`` and ``j`` (inclusive)."""
    return np.vstack([outer[i:j + 1], inner[i:j + 1][::-1]])


def greedy_bands(outer: np.ndarray, inner: np.ndarray, tol: float) -> list[tuple[int, int]]:
    """Group consecutive rungs into bands whose hull excess is at most ``tol`` metres.

    ``outer`` and ``inner`` (N, 2) are the ends of N rungs in ``(r, y)``. Returns
    ``[(i0, i1), (i1, i2), ...]`` covering rungs 0..N-1; adjacent bands share a rung.
    """
    outer = np.asarray(outer, dtype=np.float64)
    inner = np.asarray(inner, dtype=np.float64)
    if outer.shape != inner.shape or outer.ndim != 2 or outer.shape[1] != 2 or len(outer) < 2:
        raise ValueError(f"greedy_bands: outer and inner must both be (N >= 2, 2), got {outer.shape}, {inner.shape}")
    def ok(i: int, j: int) -> bool:
        poly = band_polygon(outer, inner, i, j)
        return hull_excess_2d(poly, mirror=bool(poly[:, 0].min() <= 1e-9)) <= tol

    bands = []
    i, n = 0, len(outer)
    while i < n - 1:
        # Longest acceptable band from rung i: gallop, then bisect (the excess grows with
        # the band, so "acceptable" is, in practice, monotone in its end).
        good, step = i + 1, 1
        while good + step < n and ok(i, good + step):
            good += step
            step *= 2
        bad = min(good + step, n)
        while bad - good > 1:
            mid = (good + bad) // 2
            if ok(i, mid):
                good = mid
            else:
                bad = mid
        bands.append((i, good))
        i = good
    return bands


def revolve_points(polygon: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(len(polygon) * len(angles), 3) points of a 2-D ``(r, y)`` polygon at the given angles."""
    r, y = polygon[:, 0][:, None], polygon[:, 1][:, None]
    c, s = np.cos(angles)[None, :], np.sin(angles)[None, :]
    return np.stack([r * c, np.broadcast_to(y, (len(polygon), len(angles))), r * s], axis=-1).reshape(-1, 3)


def revolved_hull_points(polygon: np.ndarray, segments: int, wedges: int) -> list[np.ndarray]:
    """Point sets whose hulls cover a revolved 2-D piece.

    A piece touching the axis is one hull sampled at the ``segments`` angles of the visual
    mesh; any other is split into ``wedges`` angular wedges (``segments % wedges == 0``), each
    sampled at the visual mesh's angles, so the hull contains the visual vertices.
    """
    if segments % wedges:
        raise ValueError(f"segments ({segments}) must be a multiple of wedges ({wedges})")
    polygon = np.asarray(polygon, dtype=np.float64)
    if polygon[:, 0].min() <= 1e-9:
        return [revolve_points(polygon, 2 * math.pi * np.arange(segments) / segments)]
    per = segments // wedges
    out = []
    for w in range(wedges):
        angles = 2 * math.pi * (w * per + np.arange(per + 1)) / segments
        out.append(revolve_points(polygon, angles))
    return out


def tube_hull_points(path: np.ndarray, half_width: np.ndarray, half_depth: np.ndarray, chunks: int,
                     sides: int = 12) -> list[np.ndarray]:
    """Point sets of a chain of ``chunks`` hulls along a tube (see :func:`geometry.sweep_tube`)."""
    path = np.asarray(path, dtype=np.float64)
    k = len(path)
    a = np.broadcast_to(np.asarray(half_width, dtype=np.float64), (k,))
    b = np.broadcast_to(np.asarray(half_depth, dtype=np.float64), (k,))
    t = np.gradient(path, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = np.stack([-t[:, 1], t[:, 0], np.zeros(k)], axis=1)
    psi = 2 * math.pi * np.arange(sides) / sides
    # Sections are polygons inscribed in the ellipse: scale them out so they circumscribe it.
    grow = 1.0 / math.cos(math.pi / sides)
    rings = (path[:, None, :] + grow * (a[:, None] * np.cos(psi)[None])[..., None] * n[:, None, :]
             + grow * (b[:, None] * np.sin(psi)[None])[..., None] * np.array([0, 0, 1.0]))
    edges = np.linspace(0, k - 1, chunks + 1).round().astype(int)
    return [rings[i0:i1 + 1].reshape(-1, 3) for i0, i1 in zip(edges[:-1], edges[1:], strict=True)]


def hull_mesh(points: np.ndarray) -> trimesh.Trimesh:
    """Convex hull of (N, 3) points as a closed mesh with outward faces."""
    hull = trimesh.convex.convex_hull(np.asarray(points, dtype=np.float64))
    if hull.volume <= 0:
        raise ValueError("hull_mesh: degenerate point set (zero volume)")
    return hull


def inside_hulls(points: np.ndarray, hulls: list[trimesh.Trimesh], tol: float = 1e-9) -> np.ndarray:
    """(P,) bool: whether each point lies inside (or on) at least one convex hull."""
    points = np.asarray(points, dtype=np.float64)
    inside = np.zeros(len(points), dtype=bool)
    for h in hulls:
        n = h.face_normals
        off = np.sum(n * h.triangles[:, 0], axis=1)
        inside |= np.all(points @ n.T - off[None] <= tol, axis=1)
    return inside


def distance_outside_hulls(points: np.ndarray, hulls: list[trimesh.Trimesh]) -> np.ndarray:
    """(P,) distance (metres) of each point to the union of the hulls; 0 inside."""
    points = np.asarray(points, dtype=np.float64)
    d = np.zeros(len(points))
    out = ~inside_hulls(points, hulls)
    if out.any():
        best = np.full(int(out.sum()), np.inf)
        for h in hulls:
            _, dist, _ = trimesh.proximity.closest_point(h, points[out])
            best = np.minimum(best, dist)
        d[out] = best
    return d


def wedges_for_radius(r: float, chord_tol: float, segments: int) -> int:
    """Fewest angular wedges (a divisor of ``segments``, >= 6) whose chords across an arc of
    radius ``r`` stay within ``chord_tol``: the cavity loses at most that much depth."""
    for k in sorted(d for d in range(6, segments + 1) if segments % d == 0):
        if r * (1.0 - math.cos(math.pi / k)) <= chord_tol:
            return k
    return segments


def shell_hull_points(outer: np.ndarray, inner: np.ndarray, *, segments: int, tol: float, chord_tol: float,
                      max_parts: int, extra_last: np.ndarray | None = None) -> list[np.ndarray]:
    """Hull point sets of a revolved shell given by rungs (see :func:`greedy_bands`).

    A band touching the axis becomes one full-revolution hull; another band is cut into the
    fewest wedges whose chords across its inner surface stay within ``chord_tol`` (the hull
    of a wedge necessarily cuts across the concave inner arc). ``extra_last`` (M, 2) profile
    points (a rim lip) join the last band. Both tolerances grow by half until the part count
    is at most ``max_parts``.
    """
    inner_r = np.asarray(inner, dtype=np.float64)[:, 0]
    while True:
        bands = greedy_bands(outer, inner, tol)
        polys = [band_polygon(outer, inner, i, j) for i, j in bands]
        if extra_last is not None:
            polys[-1] = np.vstack([polys[-1], extra_last])
        pts = []
        for (i, j), poly in zip(bands, polys, strict=True):
            k = wedges_for_radius(float(inner_r[i:j + 1].max()), chord_tol, segments)
            pts += revolved_hull_points(poly, segments, k)
        if len(pts) <= max_parts or tol > 0.05:
            return pts
        tol *= 1.5
        chord_tol *= 1.5
