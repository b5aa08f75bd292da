"""Exact penetration tests between the convex collision hulls of placed objects.

Every object is the union of its model's convex collision parts (the same hulls SAPIEN
simulates), scaled by the placement's ``mesh_scale`` and posed in the world frame.

Two convex parts ``A`` and ``B`` overlap iff the origin lies inside their Minkowski
difference ``A - B = {a - b}``, itself a convex polytope: the hull of all vertex
differences. With the polytope's facets ``n . x + c <= 0`` (unit outward normals):

* the **penetration depth** (the length of the smallest translation of ``B`` that
  separates the parts, in any direction) is ``min_f (-c_f)`` when the origin is inside;
* translating ``B`` by ``t u`` keeps the parts overlapping exactly for ``t`` in an
  interval obtained by clipping the ray ``t u`` against the facets, which gives the
  smallest **in-plane** translation that separates two unions of parts: the smallest ``t``
  outside every part pair's interval, minimised over a fan of directions ``u`` in the
  table plane (world x, y).

Both are exact for the polytopes (up to the direction fan for the in-plane case); a gap
``clearance`` is added by moving every facet outwards by that distance.

Translating ``B`` by ``d`` only shifts the difference: ``A - (B + d) = (A - B) - d``, so a
part pair's facets need one hull computation per posing, whatever the translations after
it (:class:`FacetCache`, which the physical refinement's many pushes reuse).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import ConvexHull, QhullError

if TYPE_CHECKING:
    from data.objects.model import ObjectModel
    from data.scene_spec import PlacedObject

_CANONICAL_HULLS: dict[str, list[np.ndarray]] = {}
_POSINGS = itertools.count()


def canonical_hulls(model: ObjectModel) -> list[np.ndarray]:
    """Hull vertices (k_i, 3) of each convex collision part, canonical frame, metres (cached)."""
    key = str(model.path)
    if key not in _CANONICAL_HULLS:
        parts = []
        for mesh in model.collision_meshes():
            v = np.unique(np.asarray(mesh.vertices, dtype=np.float64).round(9), axis=0)
            try:
                v = v[ConvexHull(v).vertices]
            except QhullError:  # a degenerate (flat) part: keep its vertices as they are
                pass
            parts.append(v)
        if not parts:
            raise ValueError(f"model {model.category}/{model.model_id} has no collision parts")
        _CANONICAL_HULLS[key] = parts
    return _CANONICAL_HULLS[key]


@dataclass
class PosedHulls:
    """The world-frame collision parts of one placed object.

    ``parts`` list of (k_i, 3) hull vertices; ``lo``/``hi`` (P, 3) per-part bounding boxes.
    ``posing`` identifies the placement the parts were built from and ``offset`` (3,) is the
    translation applied since (metres): copies made by :meth:`translated` share the posing.
    """

    parts: list[np.ndarray]
    lo: np.ndarray
    hi: np.ndarray
    posing: int = field(default_factory=lambda: next(_POSINGS))
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def from_parts(cls, parts: list[np.ndarray]) -> PosedHulls:
        return cls(parts, np.stack([p.min(0) for p in parts]), np.stack([p.max(0) for p in parts]))

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) bounding box of the whole object."""
        return self.lo.min(0), self.hi.max(0)

    def translated(self, d: np.ndarray) -> PosedHulls:
        d = np.asarray(d, dtype=np.float64)
        return PosedHulls([p + d for p in self.parts], self.lo + d, self.hi + d, self.posing, self.offset + d)

    @property
    def min_z(self) -> float:
        return float(self.lo[:, 2].min())


def pose_hulls(model: ObjectModel, obj: PlacedObject) -> PosedHulls:
    """World-frame collision parts of ``obj`` (a placement of ``model``)."""
    T = obj.pose
    s = obj.mesh_scale
    return PosedHulls.from_parts([(v * s) @ T[:3, :3].T + T[:3, 3] for v in canonical_hulls(model)])


def minkowski_facets(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """(F, 4) facets ``[n, c]`` (unit outward ``n``; inside: ``n . x + c <= 0``) of ``A - B``.

    ``a`` (k, 3), ``b`` (m, 3) vertices of two convex parts. None when the difference is
    degenerate (flat parts), which then never counts as overlapping.
    """
    diff = (a[:, None, :] - b[None, :, :]).reshape(-1, 3)
    try:
        return ConvexHull(diff).equations
    except QhullError:
        return None


class FacetCache:
    """Part-pair geometry of two objects, computed once per pair of posings.

    The facets of ``A_i - B_j`` are stored for the parts as posed (offset zero); for
    translated copies the planes shift by the relative offset, ``c' = c - n . (oa - ob)``,
    which is exact. A pair whose hull was never needed keeps its GJK distance bound and
    the relative offset it was taken at: moving by ``delta`` lowers the distance by at most
    ``|delta|``. Keep one cache per scene being refined: it grows with the part pairs that
    came close.
    """

    def __init__(self) -> None:
        self._facets: dict[tuple[int, int, int, int], np.ndarray | None] = {}
        self._bounds: dict[tuple[int, int, int, int], tuple[float, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self._facets)

    def facets(self, a: PosedHulls, b: PosedHulls, i: int, j: int) -> np.ndarray | None:
        """(F, 4) facets of part ``i`` of ``a`` minus part ``j`` of ``b``, as they are now."""
        key = (a.posing, b.posing, i, j)
        rel = a.offset - b.offset
        if key not in self._facets:
            eq = minkowski_facets(a.parts[i], b.parts[j])
            if eq is not None:
                eq = eq.copy()
                eq[:, 3] += eq[:, :3] @ rel  # back to the parts as posed
            self._facets[key] = eq
        eq = self._facets[key]
        if eq is None:
            return None
        out = eq.copy()
        out[:, 3] -= eq[:, :3] @ rel
        return out

    def lower_bound(self, a: PosedHulls, b: PosedHulls, i: int, j: int, stop_above: float) -> float:
        """A lower bound (metres) on the distance between part ``i`` of ``a`` and ``j`` of ``b``."""
        key = (a.posing, b.posing, i, j)
        rel = a.offset - b.offset
        shifted = -math.inf
        if key in self._bounds:
            bound, at = self._bounds[key]
            shifted = bound - float(np.linalg.norm(rel - at))
            if shifted > stop_above:
                return shifted
        if key in self._facets:
            eq = self.facets(a, b, i, j)
            # Every point x of the difference has |x| >= -n . x >= c for each facet.
            return 0.0 if eq is None else max(float(eq[:, 3].max()), shifted, 0.0)
        bound = separation_lower_bound(a.parts[i], b.parts[j], stop_above)
        self._bounds[key] = (bound, rel)
        return bound


_SUBSETS = {k: [c for r in range(1, k + 1) for c in itertools.combinations(range(k), r)] for k in range(1, 5)}


def _closest_on_simplex(W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Point of conv(W) (k <= 4 points, (k, 3)) nearest the origin, and the indices of the
    smallest sub-simplex holding it (every face tried: k <= 4 keeps that cheap and exact)."""
    best, best_idx, best_n = W[0], np.array([0]), float(W[0] @ W[0])
    for sub in _SUBSETS[len(W)]:
        P = W[list(sub)]
        if len(P) == 1:
            x, lam = P[0], np.ones(1)
        else:
            M = (P[1:] - P[0]).T  # (3, k-1)
            mu, *_ = np.linalg.lstsq(M, -P[0], rcond=None)
            lam = np.concatenate([[1.0 - mu.sum()], mu])
            if np.any(lam < -1e-12):
                continue
            x = P[0] + M @ mu
        n = float(x @ x)
        if n < best_n - 1e-18:
            best, best_idx, best_n = x, np.array(sub)[lam > 1e-12] if len(P) > 1 else np.array(sub), n
    return best, best_idx


def separation_lower_bound(a: np.ndarray, b: np.ndarray, stop_above: float, max_iter: int = 32) -> float:
    """A lower bound (metres) on the distance between two convex parts; 0 when they touch.

    GJK on the Minkowski difference ``A - B``: the simplex's point nearest the origin gives
    the search direction, the support value along it bounds the distance from below (a
    separating plane). Returns as soon as that bound exceeds ``stop_above``, or the
    converged distance; a cheap filter in front of the exact hull computations.
    """
    def support(v: np.ndarray) -> np.ndarray:  # point of A - B minimising d . v
        return a[int(np.argmin(a @ v))] - b[int(np.argmax(b @ v))]

    W = np.array([a.mean(0) - b.mean(0)])
    x = W[0]
    lower = 0.0
    for _ in range(max_iter):
        n = float(np.linalg.norm(x))
        if n < 1e-9:
            return 0.0
        s = support(x)
        lower = max(lower, float(s @ x) / n)
        if lower > stop_above or n - lower < 1e-7:
            return max(lower, 0.0)
        if np.any(np.all(np.abs(W - s) < 1e-15, axis=1)):
            break  # no progress possible in floating point
        W = np.vstack([W, s])
        x, keep = _closest_on_simplex(W)
        W = W[keep]
        if len(W) == 4:  # a full tetrahedron around the origin: overlapping
            return 0.0
    return max(lower, 0.0)


def _boxes_close(a: PosedHulls, b: PosedHulls, margin: float) -> np.ndarray:
    """(Pa, Pb) bool: part bounding boxes closer than ``margin`` on every axis."""
    gap = np.maximum(b.lo[None, :, :] - a.hi[:, None, :], a.lo[:, None, :] - b.hi[None, :, :])
    return np.all(gap < margin, axis=2)


def penetration_depth(a: PosedHulls, b: PosedHulls, clearance: float = 0.0,
                      cache: FacetCache | None = None) -> float:
    """Deepest part-pair penetration (metres) of two objects; 0 when they are apart.

    With ``clearance`` > 0 the parts are grown by that gap first, so a positive value then
    also flags parts closer than ``clearance``. ``cache`` reuses facets across calls.
    """
    cache = FacetCache() if cache is None else cache
    depth = 0.0
    lo_a, hi_a = a.box
    lo_b, hi_b = b.box
    if np.any(lo_b - hi_a >= clearance) or np.any(lo_a - hi_b >= clearance):
        return 0.0
    close = _boxes_close(a, b, clearance)
    for i, j in zip(*np.nonzero(close), strict=True):
        if cache.lower_bound(a, b, i, j, clearance) > clearance:
            continue
        eq = cache.facets(a, b, i, j)
        if eq is None:
            continue
        c = eq[:, 3] - clearance
        if np.all(c < 0):
            depth = max(depth, float(np.min(-c)))
    return depth


def overlapping_pairs(objects: list[PosedHulls], clearance: float = 0.0,
                      cache: FacetCache | None = None) -> list[tuple[float, int, int]]:
    """(depth, i, j) with i < j for every pair of ``objects`` whose hulls, grown by
    ``clearance``, overlap (:func:`penetration_depth` > 0), deepest first."""
    out = []
    for i in range(len(objects)):
        for j in range(i + 1, len(objects)):
            d = penetration_depth(objects[i], objects[j], clearance, cache)
            if d > 0:
                out.append((d, i, j))
    return sorted(out, reverse=True)


def plane_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors evenly spread in the world x-y plane."""
    if n < 3:
        raise ValueError(f"need at least 3 in-plane directions, got {n}")
    a = np.arange(n) * (2 * math.pi / n)
    return np.stack([np.cos(a), np.sin(a), np.zeros(n)], axis=1)


def _ray_intervals(eq: np.ndarray, dirs: np.ndarray, clearance: float) -> tuple[np.ndarray, np.ndarray]:
    """Per direction the parameter interval (lo, hi) of the ray ``t u`` inside the grown
    polytope ``eq`` ((inf, inf) where the ray misses it)."""
    nu = dirs @ eq[:, :3].T  # (K, F)
    rhs = -(eq[:, 3] - clearance)  # n . (t u) <= rhs
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = rhs[None, :] / nu
    upper = np.where(nu > 1e-12, bound, np.inf).min(axis=1)
    lower = np.where(nu < -1e-12, bound, -np.inf).max(axis=1)
    # A facet parallel to the ray that the origin is outside of excludes the whole ray.
    blocked = np.any((np.abs(nu) <= 1e-12) & (rhs[None, :] < 0), axis=1)
    lower = np.maximum(lower, 0.0)
    empty = blocked | (lower >= upper)
    return np.where(empty, np.inf, lower), np.where(empty, np.inf, upper)


@dataclass
class Separation:
    """Smallest in-plane translation ``vector`` (3,) of object B that separates it from A."""

    vector: np.ndarray
    distance: float
    part_pairs: int


def separating_translation(a: PosedHulls, b: PosedHulls, clearance: float = 0.0, directions: int = 72,
                           start_margin: float = 0.02, max_distance: float = 0.5,
                           cache: FacetCache | None = None) -> Separation:
    """Smallest translation of ``b`` in the world x-y plane after which no part of ``b``
    is within ``clearance`` of a part of ``a`` (zero vector when already apart).

    Part pairs farther apart than the search margin cannot be reached by a shorter move,
    so the margin doubles until the answer is shorter than it (exact up to the direction
    fan). ``ValueError`` if no separation within ``max_distance`` exists (a caller that can
    move only so far should say so here: the search's cost grows with the distance).
    ``cache`` reuses part-pair facets across calls (and, without one, across the margins).
    """
    cache = FacetCache() if cache is None else cache
    dirs = plane_directions(directions)
    margin = start_margin
    while True:
        # In-plane moves never change heights: parts whose z ranges miss each other never meet.
        close = _boxes_close(a, b, clearance + margin)
        z_overlap = (b.lo[None, :, 2] < a.hi[:, None, 2] + clearance) & (a.lo[:, None, 2] < b.hi[None, :, 2] + clearance)
        pairs = list(zip(*np.nonzero(close & z_overlap), strict=True))
        los, his = [], []
        for i, j in pairs:
            # Parts farther apart than the margin cannot be reached by a shorter move.
            if cache.lower_bound(a, b, i, j, clearance + margin) > clearance + margin:
                continue
            # Translating B by d overlaps A iff d lies in A - B.
            eq = cache.facets(a, b, i, j)
            if eq is None:
                continue
            lo, hi = _ray_intervals(eq, dirs, clearance)
            if np.isfinite(hi).any():  # a pair that no ray of the fan meets constrains nothing
                los.append(lo)
                his.append(hi)
        if not los:
            return Separation(np.zeros(3), 0.0, len(pairs))
        lo = np.stack(los, axis=1)  # (K, P)
        hi = np.stack(his, axis=1)
        cand = np.concatenate([np.zeros((len(dirs), 1)), np.where(np.isfinite(hi), hi, np.nan)], axis=1)  # (K, C)
        inside = (lo[:, None, :] <= cand[:, :, None]) & (cand[:, :, None] < hi[:, None, :] - 1e-12)
        feasible = ~inside.any(axis=2) & np.isfinite(cand)
        t = np.where(feasible, cand, np.inf).min(axis=1)  # (K,)
        k = int(np.argmin(t))
        best = float(t[k])
        if best < margin:
            return Separation(dirs[k] * best, best, len(pairs))
        if margin >= max_distance:
            raise ValueError(f"no in-plane separation shorter than {max_distance} m")
        margin = min(2 * margin, max_distance)
