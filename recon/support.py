"""Table support: the table plane from the scene points, and objects set down on it.

The plane is found with Open3D's RANSAC (``segment_plane``) on the frame's points that
belong to no object, in the world frame, then refitted by least squares to its inliers (the
RANSAC model is the best of random triples; the refit averages the sensor noise away). Its
normal is oriented towards world +z.

As in the thesis (3.3.6), an object is set down by moving it along the world up axis (its
"z-position") until the lowest vertex of its collision hulls touches the plane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Literal

import numpy as np

from data.conventions import backproject

if TYPE_CHECKING:
    from data.nocs_format import Frame
    from data.objects.model import ObjectModel
    from data.scene_spec import PlacedObject


@dataclass(frozen=True)
class SupportConfig:
    """RANSAC and placement settings (metres).

    ``max_points`` random points are kept for RANSAC; ``max_tilt_deg`` bounds the angle
    between the fitted normal and world +z (a larger one means the camera poses are not in
    the table-aligned world frame the conventions assume, and the fit is rejected);
    ``clearance_m`` is the gap left under an object set down on the plane.
    """

    distance_threshold_m: float = 0.004
    ransac_n: int = 3
    iterations: int = 1000
    max_points: int = 60000
    seed: int = 0
    max_tilt_deg: float = 10.0
    clearance_m: float = 0.0005

    def __post_init__(self) -> None:
        if self.distance_threshold_m <= 0 or self.iterations < 1 or self.ransac_n < 3:
            raise ValueError(f"SupportConfig: invalid RANSAC settings {self}")


@dataclass(frozen=True)
class TablePlane:
    """The plane ``normal . x + offset = 0`` (world frame, unit ``normal`` with n_z > 0).

    ``inliers`` RANSAC inlier count, ``rms_m`` their RMS distance to the refitted plane.
    """

    normal: np.ndarray
    offset: float
    inliers: int = 0
    rms_m: float = 0.0

    def height_at(self, x: float, y: float) -> float:
        """z (metres) of the plane above the world point (x, y)."""
        n = self.normal
        return float(-(self.offset + n[0] * x + n[1] * y) / n[2])

    @property
    def top_z(self) -> float:
        """Height of the plane at the table centre (x = y = 0)."""
        return self.height_at(0.0, 0.0)

    @property
    def tilt_deg(self) -> float:
        """Angle between the normal and world +z, degrees."""
        return math.degrees(math.acos(float(np.clip(self.normal[2], -1.0, 1.0))))

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(n,) signed distances (metres, positive above) of world points (n, 3)."""
        return np.asarray(points) @ self.normal + self.offset

    def to_json(self) -> dict:
        return {"normal": self.normal.tolist(), "offset": self.offset, "top_z": self.top_z,
                "tilt_deg": self.tilt_deg, "inliers": self.inliers, "rms_m": self.rms_m}


def frame_depth(frame: Frame, depth: Literal["clean", "noisy"]) -> np.ndarray:
    """The frame's clean or SimKinect depth (metres); ``ValueError`` if the noisy one is absent."""
    if depth == "clean":
        return frame.depth
    if depth == "noisy":
        if frame.depth_noisy is None:
            raise ValueError(f"frame {frame.info.get('scene_id', '?')}/{frame.frame_id}: no noisy depth "
                             "(generated without SimKinect noise); use depth='clean'")
        return frame.depth_noisy
    raise ValueError(f"depth must be 'clean' or 'noisy', got {depth!r}")


def background_points(frame: Frame, depth: Literal["clean", "noisy"], exclude: np.ndarray | None = None) -> np.ndarray:
    """(n, 3) world points of the pixels with valid depth outside ``exclude`` (H, W bool).

    ``ValueError`` if the frame has no camera pose.
    """
    if frame.camera_pose is None:
        raise ValueError(f"frame {frame.frame_id}: no camera_pose; the table plane needs world-frame points")
    d = frame_depth(frame, depth)
    keep = d > 0
    if exclude is not None:
        keep &= ~exclude
    pts = backproject(d, frame.intrinsics)[keep].astype(np.float64)
    T = np.asarray(frame.camera_pose, dtype=np.float64)
    return pts @ T[:3, :3].T + T[:3, 3]


def fit_table_plane(points: np.ndarray, cfg: SupportConfig = SupportConfig()) -> TablePlane:
    """RANSAC plane of world points (n, 3) with a least-squares refit on the inliers.

    ``ValueError`` for too few points or a plane tilted more than ``cfg.max_tilt_deg``.
    """
    import open3d as o3d

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    if len(points) < max(cfg.ransac_n, 100):
        raise ValueError(f"table plane: only {len(points)} valid scene points; need at least 100")
    rng = np.random.default_rng(cfg.seed)
    if len(points) > cfg.max_points:
        points = points[rng.choice(len(points), cfg.max_points, replace=False)]
    o3d.utility.random.seed(int(cfg.seed))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, idx = pcd.segment_plane(distance_threshold=cfg.distance_threshold_m, ransac_n=cfg.ransac_n,
                               num_iterations=cfg.iterations)
    inl = points[np.asarray(idx, dtype=np.int64)]
    if len(inl) < 3:
        raise ValueError("table plane: RANSAC found no plane")
    centre = inl.mean(axis=0)
    normal = np.linalg.svd(inl - centre, full_matrices=False)[2][-1]
    if normal[2] < 0:
        normal = -normal
    offset = -float(normal @ centre)
    rms = float(np.sqrt(np.mean((inl @ normal + offset) ** 2)))
    plane = TablePlane(normal, offset, int(len(inl)), rms)
    if plane.tilt_deg > cfg.max_tilt_deg:
        raise ValueError(f"table plane: fitted normal {normal.round(4).tolist()} is {plane.tilt_deg:.1f} deg from "
                         f"world +z (limit {cfg.max_tilt_deg}); the camera poses must be in the table-aligned world frame")
    return plane


def lowest_point(model: ObjectModel, obj: PlacedObject) -> np.ndarray:
    """World point (3,) of the object's collision hulls with the smallest z."""
    from recon.collision import pose_hulls

    hulls = pose_hulls(model, obj)
    verts = np.concatenate(hulls.parts)
    return verts[int(np.argmin(verts[:, 2]))]


def rest_on_plane(obj: PlacedObject, model: ObjectModel, plane: TablePlane, clearance: float = 0.0005) -> PlacedObject:
    """``obj`` moved along world z so that its collision hulls touch the plane (plus ``clearance``).

    The signed distance of every hull vertex to the plane is linear in the z shift
    (``n_z`` per metre), so one evaluation gives the exact shift.
    """
    from recon.collision import pose_hulls

    verts = np.concatenate(pose_hulls(model, obj).parts)
    lowest = float(plane.signed_distance(verts).min())
    dz = (clearance - lowest) / float(plane.normal[2])
    p = obj.position
    return replace(obj, position=(p[0], p[1], p[2] + dz))
