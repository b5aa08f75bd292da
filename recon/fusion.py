"""Multi-view fusion: one detection per object from the detections of several views.

Every detection is first moved to the world frame (``T_world_from_cv`` of its view). Then:

* **Clustering**: detections are taken in decreasing score order; each joins the cluster of
  its class whose (robust) centre is nearest, if closer than ``centre_radius_m`` and the
  cluster holds nothing from the same view yet, else it starts a new cluster. With
  ``merge_classes`` a cluster whose centre lies within ``centre_radius_m`` of a cluster of
  another class that has more support (summed score) is merged into it (a view that
  misclassified the object is outvoted; the thesis saw bottles taken for cans).
* **Robust average** per cluster (weights = scores): the centre and each metric extent
  are weighted medians; the rotation is a weighted chordal mean (the SVD projection of the
  weighted sum of rotation matrices) after dropping members more than
  ``rotation_outlier_deg`` from a first estimate. For symmetric objects (bottle, bowl,
  can; a mug whose handle no member saw) only the up axis is averaged: the members' up
  axes are averaged and the heading is taken from the best-scoring member.
* **Points**: the members' observed points in the world frame, concatenated and thinned
  to ``max_points``.

The fused detections are in the world frame: match them with ``T_world_from_cam = I``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from data.conventions import is_symmetric, make_sRT, split_sRT
from data.rotations import project_to_rotation, rotation_angle_deg, vector_angle_deg


@dataclass(frozen=True)
class FusionConfig:
    """Clustering radius (metres), outlier threshold (degrees), point budget, minimum support.

    A fused object must have members from at least ``min_views`` views and from at least
    ``min_view_fraction`` of the views given (rounded up): on the 30 test scenes' 11 views,
    35 of the 237 fused objects of the shipped network stood more than 4 cm from every true
    object, 18 of them seen in 1 or 2 views, while 195 of the 203 true objects were seen in
    3 or more (0.25 of 11 views rounds up to 3). With one view the fraction asks for nothing.
    Measured there: 211 fused objects (12 astray), scene CD 6.98 -> 6.36 mm; grasp success
    through the twins 71.4 -> 70.4 %, no change at 203 attempts (with the refinement's
    5 mm clearance then; at 8 mm the same twins give 81.8 %, see ``RefineConfig``).
    """

    centre_radius_m: float = 0.04
    rotation_outlier_deg: float = 30.0
    max_points: int = 8192
    min_views: int = 1
    min_view_fraction: float = 0.25
    merge_classes: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.centre_radius_m <= 0 or self.max_points < 16 or self.min_views < 1:
            raise ValueError(f"FusionConfig: invalid settings {self}")
        if not 0.0 <= self.min_view_fraction <= 1.0:
            raise ValueError(f"FusionConfig.min_view_fraction must be in [0, 1], got {self.min_view_fraction}")

    def required_views(self, n_views: int) -> int:
        """Views a fused object needs members from, out of ``n_views`` given (at most all of them)."""
        return min(n_views, max(self.min_views, math.ceil(self.min_view_fraction * n_views - 1e-9)))


@dataclass
class _Member:
    det: object  # posenet.detection.Detection
    view: int
    R: np.ndarray
    centre: np.ndarray
    extents: np.ndarray
    points: np.ndarray


def weighted_median(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per-column weighted median of ``values`` (n, d) with weights (n,)."""
    values = np.asarray(values, dtype=np.float64)
    out = np.empty(values.shape[1])
    for c in range(values.shape[1]):
        order = np.argsort(values[:, c])
        cw = np.cumsum(weights[order])
        out[c] = values[order[np.searchsorted(cw, 0.5 * cw[-1])], c]
    return out


def average_rotation(Rs: list[np.ndarray], w: np.ndarray, symmetric: bool, outlier_deg: float) -> np.ndarray:
    """Robust weighted mean rotation (see the module docstring); ``Rs[argmax w]`` gives the
    heading of a symmetric object."""
    w = np.asarray(w, dtype=np.float64)
    best = Rs[int(np.argmax(w))]
    if symmetric:
        ups = np.stack([R[:, 1] for R in Rs])
        up = (w[:, None] * ups).sum(0)
        keep = np.array([vector_angle_deg(u, up) <= outlier_deg for u in ups])
        if keep.any():
            up = (w[keep, None] * ups[keep]).sum(0)
        up /= np.linalg.norm(up)
        x = best[:, 0] - (best[:, 0] @ up) * up
        if np.linalg.norm(x) < 1e-6:  # heading axis parallel to up: any perpendicular will do
            x = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        return np.stack([x, up, np.cross(x, up)], axis=1)
    first = project_to_rotation(sum(wi * R for wi, R in zip(w, Rs, strict=True)))
    keep = np.array([rotation_angle_deg(R, first) <= outlier_deg for R in Rs])
    if not keep.any():
        return first
    return project_to_rotation(sum(wi * R for wi, R, k in zip(w, Rs, keep, strict=True) if k))


def fuse_detections(views: list[tuple[list, np.ndarray]], cfg: FusionConfig = FusionConfig()) -> list:
    """Fused world-frame detections from ``[(detections, T_world_from_cv), ...]`` per view.

    Each fused detection's ``info`` holds ``views`` (view indices of its members),
    ``members`` and ``fused_classes`` (class ids that voted).
    """
    from posenet.detection import Detection

    members: list[_Member] = []
    for v, (dets, T) in enumerate(views):
        T = np.asarray(T, dtype=np.float64)
        for d in dets:
            R, t, _ = split_sRT(d.sRT)
            pts = np.asarray(d.points, dtype=np.float64).reshape(-1, 3)
            members.append(_Member(d, v, T[:3, :3] @ R, T[:3, :3] @ t + T[:3, 3], d.extents,
                                   pts @ T[:3, :3].T + T[:3, 3]))
    members.sort(key=lambda m: -float(m.det.score))
    clusters: list[list[_Member]] = []
    for m in members:
        best, best_d = None, cfg.centre_radius_m
        for c in clusters:
            if c[0].det.class_id != m.det.class_id or any(x.view == m.view for x in c):
                continue
            centre = weighted_median(np.stack([x.centre for x in c]), np.array([x.det.score for x in c]) + 1e-9)
            dist = float(np.linalg.norm(centre - m.centre))
            if dist < best_d:
                best, best_d = c, dist
        if best is None:
            clusters.append([m])
        else:
            best.append(m)
    if cfg.merge_classes:
        clusters = _merge_across_classes(clusters, cfg.centre_radius_m)
    rng = np.random.default_rng(cfg.seed)
    need = cfg.required_views(len(views))
    out = []
    for c in clusters:
        if len({x.view for x in c}) < need:
            continue
        cls = _majority_class(c)
        voters = [x for x in c if x.det.class_id == cls]
        w = np.array([float(x.det.score) for x in voters]) + 1e-9
        centre = weighted_median(np.stack([x.centre for x in voters]), w)
        ext = weighted_median(np.stack([x.extents for x in voters]), w)
        handle_seen = [x for x in voters if x.det.handle_visible]
        symmetric = is_symmetric(cls, handle_visible=bool(handle_seen))
        rot_members = voters if symmetric or not handle_seen else handle_seen
        R = average_rotation([x.R for x in rot_members], np.array([float(x.det.score) for x in rot_members]) + 1e-9,
                             symmetric, cfg.rotation_outlier_deg)
        pts = np.concatenate([x.points for x in c]) if c else np.zeros((0, 3))
        if len(pts) > cfg.max_points:
            pts = pts[rng.choice(len(pts), cfg.max_points, replace=False)]
        diag = float(np.linalg.norm(ext))
        ids = [int(x.det.instance_id) for x in voters]
        info = {"source": "fusion", "views": sorted({x.view for x in c}), "members": len(c),
                "fused_classes": sorted({int(x.det.class_id) for x in c}),
                "member_sources": sorted({str(x.det.info.get("source", "?")) for x in c}),
                "frame_id": "fused",
                "camera_centres": [np.asarray(views[v][1], dtype=np.float64)[:3, 3].tolist()
                                   for v in sorted({x.view for x in c})]}
        out.append(Detection(class_id=cls, score=float(np.mean(w)), sRT=make_sRT(R, centre, diag), scales=ext / diag,
                             points=pts, handle_visible=bool(handle_seen) if cls == 6 else None,
                             instance_id=max(set(ids), key=ids.count), info=info))
    return out


def _support(c: list[_Member]) -> float:
    return float(sum(x.det.score for x in c))


def _majority_class(c: list[_Member]) -> int:
    votes: dict[int, float] = {}
    for x in c:
        votes[int(x.det.class_id)] = votes.get(int(x.det.class_id), 0.0) + float(x.det.score)
    return max(votes, key=lambda k: (votes[k], -k))


def _merge_across_classes(clusters: list[list[_Member]], radius: float) -> list[list[_Member]]:
    """Fold each cluster into a better-supported cluster of another class nearby."""
    clusters = sorted(clusters, key=_support, reverse=True)
    centres = [np.median(np.stack([x.centre for x in c]), axis=0) for c in clusters]
    merged: list[list[_Member]] = []
    merged_centres: list[np.ndarray] = []
    for c, cc in zip(clusters, centres, strict=True):
        target = None
        for k, mc in enumerate(merged_centres):
            if merged[k][0].det.class_id != c[0].det.class_id and np.linalg.norm(mc - cc) < radius:
                target = k
                break
        if target is None:
            merged.append(list(c))
            merged_centres.append(cc)
        else:
            merged[target].extend(c)
    return merged
