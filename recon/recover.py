"""Objects the pose network missed, recovered from the depth image, and duplicates removed.

A twin that relies on the network alone loses every object it misses (with the tiny
network, the target was absent from the twin in 72 of 203 grasp attempts). The observed
depth still shows those objects: points above the table that no detection explains.

:func:`recover_detections` (one view, camera frame in and out):

1. **Unexplained points**: valid depth pixels more than ``min_height_m`` above the table
   plane, outside every detection's mask (grown by ``mask_margin_px``) and outside every
   detection's box (grown by ``box_margin_m``), so that the fringe of a detected object
   does not come back as a second one.
2. **Clusters**: Open3D DBSCAN (``cluster_eps_m``) on a ``voxel_m`` grid of those points;
   each voxel's pixels join its cluster (the eps bridges the gaps that depth noise leaves in
   a mug's or bowl's thin rim seen from above). Clusters of fewer than ``min_cluster_voxels``
   voxels (surface area, whatever the image resolution), a footprint outside ``[min_extent_m, max_extent_m]`` or lower than
   ``min_object_height_m`` are noise or clutter, not objects. Clusters closer than
   ``merge_gap_m`` whose union fits in ``merge_max_extent_m`` are one object first: a rim
   broken by depth shadows comes out as arcs, a mug's handle apart from its body. The price:
   two missed objects standing close together can come back as one.
3. **Box**: gravity-aligned, as an object standing on the table is: the minimum-area
   rectangle of the footprint (world xy), from the table up to the 99.5th-percentile
   height; canonical y is world up and the longer footprint axis canonical x (a mug's
   handle axis).
4. **Class**: every tabletop class is tried through the CAD matcher at that box (a mug
   both ways round); the class whose best model fits the points best (lowest matching
   distance) is the object's. The detection carries ``info["source"] = "recovered"`` and
   the per-class distances.

:func:`remove_duplicates` keeps, of two detections whose world footprints overlap by more
than ``duplicate_overlap`` of the smaller one (a cross-class pair or a split detection),
the one with more observed points.

Frames: the camera is OpenCV (x right, y down, z forward); world z is up; metres.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from data.conventions import MUG_CLASS_ID, TABLETOP_CLASS_IDS, backproject, nine_dof_from_metric, split_sRT
from posenet.detection import Detection
from recon.baselines.planes import min_area_rectangle

if TYPE_CHECKING:
    from recon.matching import ModelMatcher
    from recon.support import TablePlane

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecoveryConfig:
    """How missed objects are found (see the module docstring); lengths in metres.

    ``enabled``: off gives the thesis's pipeline (the twin holds what the network found);
    ``dedupe``: remove duplicate detections (independently of ``enabled``).
    """

    enabled: bool = True
    dedupe: bool = True
    min_height_m: float = 0.01
    mask_margin_px: int = 4
    box_margin_m: float = 0.01
    voxel_m: float = 0.004
    cluster_eps_m: float = 0.02
    min_cluster_voxels: int = 40
    merge_gap_m: float = 0.03
    merge_max_extent_m: float = 0.18
    min_extent_m: float = 0.03
    max_extent_m: float = 0.35
    min_object_height_m: float = 0.025
    duplicate_overlap: float = 0.5
    score: float = 0.05

    def __post_init__(self) -> None:
        for name in ("min_height_m", "voxel_m", "cluster_eps_m", "min_extent_m", "max_extent_m",
                     "min_object_height_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RecoveryConfig.{name} must be positive, got {getattr(self, name)!r}")
        if not self.min_extent_m < self.max_extent_m:
            raise ValueError(f"RecoveryConfig: min_extent_m {self.min_extent_m} must be below max_extent_m "
                             f"{self.max_extent_m}")
        if not 0 < self.duplicate_overlap <= 1:
            raise ValueError(f"RecoveryConfig.duplicate_overlap must be in (0, 1], got {self.duplicate_overlap}")
        if self.mask_margin_px < 0 or self.min_cluster_voxels < 1:
            raise ValueError("RecoveryConfig: mask_margin_px >= 0 and min_cluster_voxels >= 1 needed")


# --------------------------------------------------------------------------- geometry


def world_box(det: Detection, T_world_from_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R (3, 3), centre (3,), extents (3,)) of a detection's box in the world frame."""
    R, t, _ = split_sRT(det.sRT)
    T = np.asarray(T_world_from_cam, dtype=np.float64)
    return T[:3, :3] @ R, T[:3, :3] @ t + T[:3, 3], det.extents


def inside_boxes(points: np.ndarray, boxes: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                 margin: float) -> np.ndarray:
    """(n,) bool: world points inside any box grown by ``margin`` on every side."""
    inside = np.zeros(len(points), dtype=bool)
    for R, c, ext in boxes:
        local = (points - c) @ R
        inside |= np.all(np.abs(local) <= ext / 2 + margin, axis=1)
    return inside


def footprint(R: np.ndarray, centre: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """(k, 2) convex polygon (counter-clockwise) of a world box's projection onto the table (xy)."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    corners = (signs * extents / 2) @ R.T + centre
    return convex_hull_xy(corners[:, :2])


def convex_hull_xy(xy: np.ndarray) -> np.ndarray:
    """(k, 2) counter-clockwise convex hull of points (n, 2); empty when degenerate (fewer
    than 3 points, or all on a line)."""
    from scipy.spatial import ConvexHull, QhullError

    if len(xy) < 3:
        return xy[:0]
    try:
        return xy[ConvexHull(xy).vertices]
    except QhullError:
        return xy[:0]


def voxel_means(points: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """(mean of the points (n, d) in each occupied cell of a ``size`` grid (m, d), the cell
    index of every point (n,))."""
    if len(points) == 0:
        return points[:0], np.zeros(0, dtype=np.int64)
    keys = np.floor(points / size).astype(np.int64)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    n = int(inverse.max()) + 1
    centres = np.zeros((n, points.shape[1]))
    np.add.at(centres, inverse, points)
    return centres / np.bincount(inverse, minlength=n)[:, None], inverse


def polygon_area(poly: np.ndarray) -> float:
    """Area of a simple polygon (k, 2), any orientation."""
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def clip_convex(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Intersection of two convex polygons (Sutherland-Hodgman; ``clip`` counter-clockwise)."""
    out = subject
    for i in range(len(clip)):
        if len(out) == 0:
            break
        a, b = clip[i], clip[(i + 1) % len(clip)]
        edge = b - a
        # signed side of every vertex of the current polygon (>= 0: left of or on a -> b)
        sides = edge[0] * (out[:, 1] - a[1]) - edge[1] * (out[:, 0] - a[0])
        pts, nxt = out, []
        for j in range(len(pts)):
            p, q = pts[j], pts[(j + 1) % len(pts)]
            sp, sq = float(sides[j]), float(sides[(j + 1) % len(pts)])
            if sp >= 0:
                nxt.append(p)
            if (sp >= 0) != (sq >= 0):
                nxt.append(p + (q - p) * (sp / (sp - sq)))
        out = np.array(nxt).reshape(-1, 2)
    return out


def footprint_overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection area over the smaller footprint's area (0 when either is degenerate)."""
    small = min(polygon_area(a), polygon_area(b))
    if small <= 0:
        return 0.0
    return polygon_area(clip_convex(a, b)) / small


# --------------------------------------------------------------------------- recovery


def unexplained_pixels(depth: np.ndarray, intrinsics: np.ndarray, T_world_from_cam: np.ndarray,
                       plane: TablePlane, detections: list[Detection], cfg: RecoveryConfig
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(pixel rows/cols (n, 2), world points (n, 3)) above the table that no detection explains."""
    T = np.asarray(T_world_from_cam, dtype=np.float64)
    valid = np.isfinite(depth) & (depth > 0)
    explained = np.zeros(depth.shape, dtype=bool)
    for d in detections:
        if d.mask.shape == depth.shape:
            explained |= d.mask
    if cfg.mask_margin_px > 0 and explained.any():
        k = 2 * cfg.mask_margin_px + 1
        explained = cv2.dilate(explained.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    rows, cols = np.nonzero(valid & ~explained)
    cam = backproject(depth, intrinsics)[rows, cols].astype(np.float64)
    world = cam @ T[:3, :3].T + T[:3, 3]
    keep = plane.signed_distance(world) > cfg.min_height_m
    if detections and keep.any():
        boxes = [world_box(d, T) for d in detections]
        keep[keep] &= ~inside_boxes(world[keep], boxes, cfg.box_margin_m)
    return np.stack([rows[keep], cols[keep]], axis=1), world[keep]


def cluster_points(world: np.ndarray, cfg: RecoveryConfig) -> list[tuple[np.ndarray, int]]:
    """(index array into ``world`` (n, 3), voxel count) per DBSCAN cluster of its voxel grid."""
    import open3d as o3d

    if len(world) == 0:
        return []
    centres, inverse = voxel_means(world, cfg.voxel_m)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centres))
    labels = np.asarray(pcd.cluster_dbscan(eps=cfg.cluster_eps_m, min_points=3, print_progress=False))
    point_labels = labels[inverse]
    n = int(labels.max()) + 1 if len(labels) else 0
    groups = merge_close_clusters([centres[labels == k] for k in range(n)], cfg)
    out = []
    for members in groups:
        sel = np.isin(point_labels, members)
        out.append((np.nonzero(sel)[0], int(np.isin(labels, members).sum())))
    return out


def merge_close_clusters(clusters: list[np.ndarray], cfg: RecoveryConfig) -> list[list[int]]:
    """Groups of cluster indices: clusters (each (m, 3) world points) nearer than
    ``merge_gap_m`` to each other are joined while the union's footprint diagonal stays
    within ``merge_max_extent_m``."""
    from scipy.spatial import cKDTree

    groups = [[k] for k in range(len(clusters))]
    points = list(clusters)
    merged = True
    while merged:
        merged = False
        trees = [cKDTree(p[:, :2]) for p in points]
        for a in range(len(points)):
            for b in range(a + 1, len(points)):
                both = np.concatenate([points[a], points[b]])[:, :2]
                if np.linalg.norm(both.max(0) - both.min(0)) > cfg.merge_max_extent_m:
                    continue
                if trees[a].sparse_distance_matrix(trees[b], cfg.merge_gap_m).nnz == 0:
                    continue
                groups[a] += groups.pop(b)
                points[a] = np.concatenate([points[a], points.pop(b)])
                merged = True
                break
            if merged:
                break
    return groups


def gravity_box(world: np.ndarray, plane: TablePlane) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R_world_from_canonical, centre, extents) of an upright box around world points:
    canonical y = world up, canonical x = the longer side of the footprint's minimum-area
    rectangle; from the table to the 99.5th-percentile height."""
    c_xy, yaw, ext_xy = min_area_rectangle(world[:, :2])
    if ext_xy[1] > ext_xy[0]:
        yaw, ext_xy = yaw + math.pi / 2, ext_xy[::-1]
    top = plane.height_at(float(c_xy[0]), float(c_xy[1]))
    h = float(np.percentile(world[:, 2], 99.5)) - top
    x = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    y = np.array([0.0, 0.0, 1.0])
    R = np.stack([x, y, np.cross(x, y)], axis=1)
    return R, np.array([c_xy[0], c_xy[1], top + h / 2]), np.array([ext_xy[0], h, ext_xy[1]])


def classify(points_cam: np.ndarray, mask: np.ndarray, R_cam: np.ndarray, t_cam: np.ndarray,
             extents: np.ndarray, matcher: ModelMatcher, T_world_from_cam: np.ndarray,
             instance_id: int, cfg: RecoveryConfig, frame_id: str) -> Detection | None:
    """The recovered detection of the class (and, for a mug, handle side) whose best model
    fits the points best; None when no class can be matched."""
    from recon.matching import MatchingError

    flip = np.diag([-1.0, 1.0, -1.0])  # half a turn about canonical y
    tried: dict[str, float] = {}
    best: tuple[float, Detection] | None = None
    for class_id in TABLETOP_CLASS_IDS:
        for k, R in enumerate([R_cam, R_cam @ flip] if class_id == MUG_CLASS_ID else [R_cam]):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, t_cam
            sRT, scales = nine_dof_from_metric(T, extents)
            det = Detection(class_id=class_id, score=cfg.score, sRT=sRT, scales=scales, points=points_cam,
                            mask=mask, instance_id=instance_id,
                            info={"frame_id": frame_id, "source": "recovered"})
            try:
                m = matcher.match(det, T_world_from_cam, instance_id=instance_id)
            except MatchingError as e:
                log.debug("recovered cluster %d as class %d: %s", instance_id, class_id, e)
                continue
            tried[f"{det.category}{'_flipped' if k else ''}"] = 1000.0 * m.distance_m
            if best is None or m.distance_m < best[0]:
                best = (m.distance_m, det)
    if best is None:
        return None
    best[1].info["class_distances_mm"] = tried
    return best[1]


def recover_detections(depth: np.ndarray, intrinsics: np.ndarray, T_world_from_cam: np.ndarray,
                       plane: TablePlane, detections: list[Detection], matcher: ModelMatcher,
                       cfg: RecoveryConfig = RecoveryConfig(), frame_id: str = "?",
                       first_instance_id: int = 1000) -> list[Detection]:
    """New detections (camera frame) for the objects above the table that ``detections``
    leave unexplained in one view; ``depth`` (H, W) metres, ``intrinsics`` (3, 3)."""
    if not cfg.enabled:
        return []
    T = np.asarray(T_world_from_cam, dtype=np.float64)
    T_cam = np.linalg.inv(T)
    pix, world = unexplained_pixels(depth, intrinsics, T, plane, detections, cfg)
    found: list[Detection] = []
    for idx, voxels in cluster_points(world, cfg):
        if voxels < cfg.min_cluster_voxels:
            continue
        pts = world[idx]
        R_w, c_w, ext = gravity_box(pts, plane)
        if not (cfg.min_extent_m <= ext[0] <= cfg.max_extent_m and ext[1] >= cfg.min_object_height_m):
            continue
        mask = np.zeros(depth.shape, dtype=bool)
        mask[pix[idx, 0], pix[idx, 1]] = True
        pts_cam = pts @ T_cam[:3, :3].T + T_cam[:3, 3]
        det = classify(pts_cam, mask, T_cam[:3, :3] @ R_w, T_cam[:3, :3] @ c_w + T_cam[:3, 3], ext, matcher, T,
                       first_instance_id + len(found), cfg, frame_id)
        if det is not None:
            log.info("%s: recovered a %s from %d unexplained pixels (footprint %.0f x %.0f mm, %.0f mm high)",
                     frame_id, det.category, len(idx), 1000 * ext[0], 1000 * ext[2], 1000 * ext[1])
            found.append(det)
    return found


def remove_duplicates(detections: list[Detection], T_world_from_cam: np.ndarray,
                      cfg: RecoveryConfig = RecoveryConfig()) -> tuple[list[Detection], list[dict]]:
    """``detections`` without duplicates (see the module docstring), and a record per removed one."""
    if not cfg.dedupe or len(detections) < 2:
        return list(detections), []
    T = np.asarray(T_world_from_cam, dtype=np.float64)
    feet = [footprint(*world_box(d, T)) for d in detections]
    order = sorted(range(len(detections)), key=lambda i: (-len(detections[i].points), -detections[i].score))
    kept: list[int] = []
    removed: list[dict] = []
    for i in order:
        dup = next((j for j in kept if footprint_overlap(feet[i], feet[j]) > cfg.duplicate_overlap), None)
        if dup is None:
            kept.append(i)
            continue
        d, o = detections[i], detections[dup]
        removed.append({"instance_id": int(d.instance_id), "class_id": int(d.class_id),
                        "reason": f"duplicate of detection {o.instance_id} (class {o.class_id}, "
                                  f"{len(o.points)} vs {len(d.points)} observed points)"})
    return [detections[i] for i in sorted(kept)], removed


__all__ = ["RecoveryConfig", "recover_detections", "remove_duplicates", "footprint_overlap", "gravity_box"]
