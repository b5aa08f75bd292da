"""The plane-based CAD matching baseline of thesis 3.2.1 (after Han et al., HZJ+21).

It uses only what a segmentation gives (each object's class and observed points), not the
9-DoF pose, and works in the world frame (z up, the table plane known):

1. **Planes**: dominant planes are extracted by repeated RANSAC (Open3D ``segment_plane``)
   from the observed points of the object and, once per model, from the model's surface
   samples. A RANSAC plane is kept only if enough of its inliers also have normals within
   ``normal_tolerance_deg`` of it and, on the exact model surfaces, most inliers' normals
   agree with it to ``model_normal_spread_deg``: without these tests a band of a cylinder (or
   of its facets) as thick as the inlier threshold passes for a plane. Normals point out of
   the object.
2. **Observed box**: a gravity-aligned oriented box: the minimum-area rectangle of the
   points' footprint, from the table top to the highest point (99.5th percentile). From a
   single top-down view this box is only as good as the points: the thin rim of a mug or
   bowl is barely observed, so its box can come out too low and too narrow (the original
   works on a fused multi-view mesh).
3. **Coarse match**: every model of the class in each of the 24 axis-aligned orientations
   (the rotation group of the cube) relative to the observed box, scored by
   ``w_size`` x the relative box size difference + ``w_plane`` x the plane pose difference
   (per observed plane, the best model plane's normal angle in radians plus its offset
   over ``plane_offset_scale_m``; a fixed cost when no model plane is within the gates)
   + ``w_up`` x the angle (radians) between the model's up axis and world +z. Models without planes are not used when any model of the class has
   one, as in the original; the plane term is dropped for an observation without planes.
4. **Fine alignment**: the ``candidates`` best models (each in its best orientation) are refined by
   Levenberg-Marquardt (``scipy.optimize.least_squares(method="lm")``) over 4 DoF: one
   uniform log-scale, the yaw about world z and the x, y translation, on the residuals of
   the box extents, the box centre and the matched planes (normal and offset).
5. **Physical violation check**: every candidate is set down on the table; then
   min-conflict search (Minton et al., 1992) picks one candidate per object so as to
   minimise the summed penetration depth of the collision hulls with the other objects'
   current choices (ties broken by the alignment cost). There is no pose refinement:
   when no candidate combination is free of contact, penetration remains (the weakness
   the thesis points out).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import ConvexHull, QhullError

from data.conventions import category_name, quat_wxyz_from_matrix, rot_z
from data.scene_spec import PlacedObject

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from data.objects.model import ObjectModel
    from posenet.detection import Detection
    from recon.support import TablePlane

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlanesConfig:
    """Baseline settings (metres, degrees; the cost weights are dimensionless)."""

    plane_threshold_m: float = 0.003
    normal_tolerance_deg: float = 10.0
    model_normal_spread_deg: float = 3.0
    min_plane_fraction: float = 0.03
    min_plane_points: int = 40
    max_planes: int = 6
    ransac_iterations: int = 300
    model_points: int = 2048
    max_observed_points: int = 4096
    w_size: float = 1.0
    w_plane: float = 1.0
    w_up: float = 3.0
    plane_offset_scale_m: float = 0.01
    plane_gate_deg: float = 20.0
    plane_gate_m: float = 0.02
    plane_unmatched_cost: float = 1.0
    size_scale_m: float = 0.01
    candidates: int = 5
    lm_max_nfev: int = 200
    conflict_steps: int = 200
    support_clearance_m: float = 0.0005
    seed: int = 0


@dataclass(frozen=True)
class Plane:
    """A plane with unit outward ``normal`` (3,), inlier ``centre`` (3,) and inlier count."""

    normal: np.ndarray
    centre: np.ndarray
    support: int


def _estimate_normals(points: np.ndarray, viewpoint: np.ndarray | None) -> np.ndarray:
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=20))
    n = np.asarray(pcd.normals)
    if viewpoint is not None:  # towards the camera: the side that was seen
        flip = ((viewpoint[None, :] - points) * n).sum(1) < 0
    else:  # outward from the centroid
        flip = ((points - points.mean(0)) * n).sum(1) < 0
    n[flip] *= -1
    return n


def extract_planes(points: np.ndarray, normals: np.ndarray, cfg: PlanesConfig, seed: int = 0,
                   max_spread_deg: float | None = None) -> list[Plane]:
    """Dominant planes of a point set (n, 3) with outward normals (n, 3), largest first.

    ``max_spread_deg``: for exact (noise-free) normals, at least half of the inliers'
    normals must also lie within this angle of the plane's: on a band of a curved (or finely
    faceted) surface the normals fan out evenly over the whole tolerance, on a flat face
    (even one with rounded edges) most of them agree.
    """
    import open3d as o3d

    pts, nrm = np.asarray(points, dtype=np.float64), np.asarray(normals, dtype=np.float64)
    total = len(pts)
    need = max(cfg.min_plane_points, int(cfg.min_plane_fraction * total))
    cos_tol = math.cos(math.radians(cfg.normal_tolerance_deg))
    planes: list[Plane] = []
    o3d.utility.random.seed(int(seed))
    for _ in range(3 * cfg.max_planes):  # rejected bands count as attempts too
        if len(pts) < need or len(planes) >= cfg.max_planes:
            break
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        model, idx = pcd.segment_plane(cfg.plane_threshold_m, 3, cfg.ransac_iterations)
        idx = np.asarray(idx, dtype=np.int64)
        if len(idx) < need:
            break
        n = np.asarray(model[:3], dtype=np.float64)
        n /= np.linalg.norm(n)
        agree = np.abs(nrm[idx] @ n) >= cos_tol
        good = idx[agree]
        flat = True
        if max_spread_deg is not None and len(good):
            core = np.abs(nrm[good] @ n) >= math.cos(math.radians(max_spread_deg))
            flat = float(np.mean(core)) >= 0.5
        if len(good) >= need and flat:
            if float(np.mean(nrm[good] @ n)) < 0:
                n = -n
            planes.append(Plane(n, pts[good].mean(0), int(len(good))))
        keep = np.ones(len(pts), dtype=bool)
        keep[idx] = False
        pts, nrm = pts[keep], nrm[keep]
    return planes


def cube_rotations() -> np.ndarray:
    """(24, 3, 3): the proper rotations that map the coordinate axes onto themselves."""
    out = []
    for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        for signs in np.ndindex(2, 2, 2):
            M = np.zeros((3, 3))
            for r, c in enumerate(perm):
                M[r, c] = 1.0 if signs[r] == 0 else -1.0
            if np.linalg.det(M) > 0:
                out.append(M)
    return np.stack(out)


def min_area_rectangle(xy: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """(centre (2,), yaw, extents (2,)) of the minimum-area rectangle around points (n, 2)."""
    try:
        hull = xy[ConvexHull(xy).vertices]
    except QhullError:
        hull = xy
    best = None
    for k in range(len(hull)):
        e = hull[(k + 1) % len(hull)] - hull[k]
        if np.linalg.norm(e) < 1e-9:
            continue
        a = math.atan2(e[1], e[0])
        R = rot_z(a)[:2, :2]
        loc = hull @ R  # coordinates along (edge, normal)
        lo, hi = loc.min(0), loc.max(0)
        area = float(np.prod(hi - lo))
        if best is None or area < best[0]:
            best = (area, a, R @ ((lo + hi) / 2), hi - lo)
    if best is None:
        return xy.mean(0), 0.0, np.zeros(2)
    return best[2], best[1], best[3]


@dataclass
class ObservedObject:
    """An observed object in the world frame: class, points, box and planes."""

    detection: Detection
    category: str
    points: np.ndarray
    centre: np.ndarray
    yaw: float
    extents: np.ndarray
    planes: list[Plane]


def observe(det: Detection, T_world_from_cam: np.ndarray, table: TablePlane, cfg: PlanesConfig,
            rng: np.random.Generator) -> ObservedObject:
    """Box and planes of one detection's points (camera frame -> world)."""
    T = np.asarray(T_world_from_cam, dtype=np.float64)
    pts = np.asarray(det.points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    if len(pts) > cfg.max_observed_points:
        pts = pts[rng.choice(len(pts), cfg.max_observed_points, replace=False)]
    top = table.height_at(*pts[:, :2].mean(0))
    c_xy, yaw, ext_xy = min_area_rectangle(pts[:, :2])
    zmax = float(np.percentile(pts[:, 2], 99.5))
    h = max(zmax - top, 1e-3)
    cams = np.asarray(det.info.get("camera_centres", [[0.0, 0.0, 0.0]]), dtype=np.float64).reshape(-1, 3)
    viewpoint = cams[0] @ T[:3, :3].T + T[:3, 3]
    normals = _estimate_normals(pts, viewpoint)
    planes = extract_planes(pts, normals, cfg, cfg.seed)
    return ObservedObject(det, category_name(det.class_id), pts, np.array([c_xy[0], c_xy[1], top + h / 2]), yaw,
                          np.array([ext_xy[0], ext_xy[1], h]), planes)


_MODEL_PLANES: dict[tuple[str, int], list[Plane]] = {}


def model_planes(model: ObjectModel, cfg: PlanesConfig) -> list[Plane]:
    """Planes of a model's surface samples (canonical frame), cached."""
    key = (str(model.path), cfg.model_points)
    if key not in _MODEL_PLANES:
        pts, nrm = model.surface_points()
        _MODEL_PLANES[key] = extract_planes(pts[: cfg.model_points], nrm[: cfg.model_points], cfg, cfg.seed,
                                            max_spread_deg=cfg.model_normal_spread_deg)
    return _MODEL_PLANES[key]


@dataclass
class Candidate:
    """One aligned model for an observed object: world rotation, centre, uniform scale, cost."""

    model: ObjectModel
    R: np.ndarray
    centre: np.ndarray
    scale: float
    coarse_cost: float
    cost: float
    placed: PlacedObject | None = None
    hulls: object = None


def _plane_pairs(obs: list[Plane], mod: list[Plane], R: np.ndarray, centre: np.ndarray, s: float,
                 cfg: PlanesConfig) -> tuple[float, list[tuple[int, int]]]:
    """Mean plane pose difference and the (observed, model) plane pairs it used.

    Each observed plane is paired with the model plane of the smallest difference (normal
    angle in radians + offset / ``plane_offset_scale_m``); a pair beyond the gates
    (``plane_gate_deg``, ``plane_gate_m``) is no correspondence: the observed plane then
    counts as unexplained (cost ``plane_unmatched_cost``) and gives the alignment no residual.
    """
    if not obs or not mod:
        return 0.0, []
    total, pairs = 0.0, []
    normals = np.stack([R @ pm.normal for pm in mod])
    centres = np.stack([R @ (s * pm.centre) + centre for pm in mod])
    for i, po in enumerate(obs):
        ang = np.arccos(np.clip(normals @ po.normal, -1.0, 1.0))
        off = np.abs((centres - po.centre) @ po.normal)
        cost = ang + off / cfg.plane_offset_scale_m
        j = int(np.argmin(cost))
        if ang[j] <= math.radians(cfg.plane_gate_deg) and off[j] <= cfg.plane_gate_m:
            total += float(cost[j])
            pairs.append((i, j))
        else:
            total += cfg.plane_unmatched_cost
    return total / len(obs), pairs


def coarse_candidates(obs: ObservedObject, models: list[ObjectModel], cfg: PlanesConfig) -> list[Candidate]:
    """The ``cfg.candidates`` best models by the coarse cost, each in its best orientation."""
    rots = cube_rotations()
    R_box = rot_z(obs.yaw)
    up = np.array([0.0, 0.0, 1.0])
    scored = []
    for m in models:
        mp = model_planes(m, cfg)
        for Q in rots:
            R = R_box @ Q
            ext_box = np.abs(Q) @ m.extents  # model extents along the box axes
            size = float(np.linalg.norm(ext_box - obs.extents) / np.linalg.norm(obs.extents))
            plane, _ = _plane_pairs(obs.planes, mp, R, obs.centre, 1.0, cfg)
            up_err = math.acos(float(np.clip(R[:, 1] @ up, -1.0, 1.0)))
            cost = cfg.w_size * size + cfg.w_plane * plane + cfg.w_up * up_err
            scored.append((cost, m, R))
    scored.sort(key=lambda x: x[0])
    # One orientation per model: equivalent orientations of a symmetric model would
    # otherwise fill the list and leave the conflict search no real alternative.
    out, seen = [], set()
    for c, m, R in scored:
        if m.model_id not in seen:
            seen.add(m.model_id)
            out.append(Candidate(m, R, obs.centre.copy(), 1.0, c, c))
        if len(out) == cfg.candidates:
            break
    return out


def refine_candidate(obs: ObservedObject, cand: Candidate, cfg: PlanesConfig) -> Candidate:
    """Levenberg-Marquardt over (log scale, yaw, x, y) on box, centre and plane residuals."""
    mp = model_planes(cand.model, cfg)
    _, pairs = _plane_pairs(obs.planes, mp, cand.R, cand.centre, 1.0, cfg)
    R_box = rot_z(obs.yaw)

    def residuals(x: np.ndarray) -> np.ndarray:
        s, dyaw = math.exp(x[0]), x[1]
        Rz = rot_z(dyaw)
        R = Rz @ cand.R
        centre = cand.centre + np.array([x[2], x[3], 0.0])
        # Box of the rotated model in the observed box frame.
        ext = np.abs(R_box.T @ R) @ (s * cand.model.extents)
        res = [(ext - obs.extents) / cfg.size_scale_m, (centre[:2] - obs.centre[:2]) / cfg.size_scale_m]
        for i, j in pairs:
            po, pm = obs.planes[i], mp[j]
            n = R @ pm.normal
            c = R @ (s * pm.centre) + centre
            res.append(n - po.normal)
            res.append([float(po.normal @ (c - po.centre)) / cfg.plane_offset_scale_m])
        return np.concatenate([np.atleast_1d(np.asarray(r, dtype=np.float64)) for r in res])

    sol = least_squares(residuals, np.zeros(4), method="lm", max_nfev=cfg.lm_max_nfev)
    s, dyaw = math.exp(sol.x[0]), sol.x[1]
    return Candidate(cand.model, rot_z(dyaw) @ cand.R, cand.centre + np.array([sol.x[2], sol.x[3], 0.0]), s,
                     cand.coarse_cost, float(0.5 * np.sum(sol.fun ** 2)))


@dataclass
class PlanesResult:
    """Chosen placements, all candidates, the summed penetration left, and timings."""

    placed: list[PlacedObject]
    chosen: list[Candidate]
    candidates: list[list[Candidate]]
    penetration_m: float
    skipped: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    conflict_steps: int = 0


def reconstruct_planes(detections: list[Detection], T_world_from_cam: np.ndarray, table: TablePlane,
                       db: ObjectDatabase, model_set: str = "open", cfg: PlanesConfig = PlanesConfig(),
                       instance_ids: list[int] | None = None) -> PlanesResult:
    """Plane-based reconstruction of the detected objects (see the module docstring)."""
    from recon.collision import penetration_depth, pose_hulls
    from recon.matching import candidate_models
    from recon.support import rest_on_plane

    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    observed: list[ObservedObject] = []
    all_cands: list[list[Candidate]] = []
    skipped = []
    for k, det in enumerate(detections):
        try:
            cat = category_name(det.class_id)
            if cat not in ("bottle", "bowl", "can", "mug"):
                raise ValueError(f"class {det.class_id} ({cat}) is not a tabletop category")
            if len(det.points) < cfg.min_plane_points:
                raise ValueError(f"{len(det.points)} observed points (need {cfg.min_plane_points})")
            models = candidate_models(db, cat, model_set)  # type: ignore[arg-type]
            if not models:
                raise ValueError(f"no {model_set}-set {cat} models")
        except ValueError as e:
            log.warning("planes baseline: skipping detection %d: %s", det.instance_id, e)
            skipped.append({"instance_id": int(det.instance_id), "class_id": int(det.class_id), "reason": str(e)})
            continue
        obs = observe(det, T_world_from_cam, table, cfg, rng)
        with_planes = [m for m in models if model_planes(m, cfg)]
        usable = with_planes if with_planes else models
        cands = [refine_candidate(obs, c, cfg) for c in coarse_candidates(obs, usable, cfg)]
        for c in cands:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = c.R, c.centre
            iid = instance_ids[k] if instance_ids is not None else k + 1
            p = PlacedObject(cat, c.model.model_id, tuple(T[:3, 3]), tuple(quat_wxyz_from_matrix(c.R)), scale=c.scale,
                             instance_id=iid)
            c.placed = rest_on_plane(p, c.model, table, cfg.support_clearance_m)
            c.hulls = pose_hulls(c.model, c.placed)
        cands.sort(key=lambda c: c.cost)
        observed.append(obs)
        all_cands.append(cands)

    # Min-conflict candidate selection on the summed penetration depth.
    n = len(all_cands)
    cache: dict[tuple[int, int, int, int], float] = {}

    def pen(a: int, ca: int, b: int, cb: int) -> float:
        key = (a, ca, b, cb) if a < b else (b, cb, a, ca)
        if key not in cache:
            cache[key] = penetration_depth(all_cands[a][ca].hulls, all_cands[b][cb].hulls)
        return cache[key]

    choice = [0] * n

    def conflict(a: int, ca: int) -> float:
        return sum(pen(a, ca, b, choice[b]) for b in range(n) if b != a)

    steps = 0
    while steps < cfg.conflict_steps:
        conflicted = [a for a in range(n) if conflict(a, choice[a]) > 0]
        if not conflicted:
            break
        steps += 1
        a = int(rng.choice(conflicted))
        options = [(conflict(a, c), all_cands[a][c].cost, c) for c in range(len(all_cands[a]))]
        choice[a] = min(options)[2]
    total = 0.5 * sum(conflict(a, choice[a]) for a in range(n))
    chosen = [all_cands[a][choice[a]] for a in range(n)]
    return PlanesResult([c.placed for c in chosen], chosen, all_cands, total, skipped,  # type: ignore[misc]
                        time.perf_counter() - t0, steps)
