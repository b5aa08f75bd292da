"""Frontier detection on the TSDF map (thesis 2.4.1 after [KSP+15]).

The map's surface voxels (observed, near the zero crossing, off the table)
are clustered into connected components; each cluster gets a gravity-aligned oriented
box (:class:`OccluderBox`: z up, its horizontal axes from the principal directions of the
cluster's xy spread). The box faces that face the sensor are the *frontier*: what lies
behind them, seen from the sensor, is unobserved. The unobserved voxels (weight 0) whose
line of sight from the sensor first crosses a cluster's box are that cluster's occluded
region; voxels inside the box grown by one voxel are dropped (an object's interior can
never be seen: the thesis filters it with the object's AABB), and the rest is summarised
by a Gaussian (:class:`OccludedRegion`: mean and covariance, world metres).

Only occluded space within ``focus_radius`` of the target matters to grasping it, so the
regions are looked for there alone (the thesis took every frontier of the scene).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from grasp.baselines.tsdf_map import VoxelGrid


@dataclass(frozen=True)
class FrontierConfig:
    """Frontier settings (metres unless noted).

    * ``surface_band_voxels``: observed voxels within this many voxels of the zero
      crossing are surface (the TSDF's distances are along the camera rays, longer than
      the true ones on a surface seen at a grazing angle: one voxel splits a box's top).
    * ``table_band``: surface voxels this close above the table top are the table.
    * ``min_cluster_voxels``: smaller surface clusters (noise, specks) occlude nothing.
    * ``max_height``: occluded space is looked for up to this far above the table.
    * ``focus_radius``: and this far from the target's observed centre.
    * ``min_region_voxels``: smaller occluded regions get no Gaussian.
    * ``max_regions``: the largest ones are kept.
    """

    surface_band_voxels: float = 1.5
    table_band: float = 0.012
    min_cluster_voxels: int = 8
    max_height: float = 0.3
    focus_radius: float = 0.2
    min_region_voxels: int = 10
    max_regions: int = 6

    def __post_init__(self) -> None:
        for name in ("surface_band_voxels", "table_band", "max_height", "focus_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FrontierConfig.{name} must be positive, got {getattr(self, name)!r}")
        for name in ("min_cluster_voxels", "min_region_voxels", "max_regions"):
            if getattr(self, name) < 1:
                raise ValueError(f"FrontierConfig.{name} must be >= 1, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class OccluderBox:
    """A surface cluster's box: ``centre`` (3,), ``axes`` (3, 3) whose columns are the box
    axes in the world (the third is z), ``half`` (3,) half extents, ``n_voxels``."""

    centre: np.ndarray
    axes: np.ndarray
    half: np.ndarray
    n_voxels: int

    def local(self, points: np.ndarray) -> np.ndarray:
        """``points`` (..., 3) world in the box frame."""
        return (np.asarray(points) - self.centre) @ self.axes

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (...,) m of world ``points`` (..., 3) to the box (negative inside)."""
        q = np.abs(self.local(points)) - self.half
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        return outside + np.minimum(q.max(axis=-1), 0.0)

    def frontier_faces(self, eye: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """(centre, outward normal) of the faces that face ``eye`` (3,): the frontier."""
        faces = []
        for a in range(3):
            for sign in (-1.0, 1.0):
                n = sign * self.axes[:, a]
                c = self.centre + n * self.half[a]
                if n @ (np.asarray(eye) - c) > 0:
                    faces.append((c, n))
        return faces


@dataclass(frozen=True)
class OccludedRegion:
    """Unobserved space behind one occluder: Gaussian ``mean`` (3,) and ``cov`` (3, 3)
    (world, m, m^2) of its ``n_voxels`` voxels; ``occluder`` indexes the boxes."""

    mean: np.ndarray
    cov: np.ndarray
    n_voxels: int
    occluder: int


@dataclass(frozen=True)
class Frontiers:
    """What frontier detection found from one sensor position ``eye``."""

    boxes: list[OccluderBox]
    regions: list[OccludedRegion]
    eye: np.ndarray


def surface_clusters(grid: VoxelGrid, table_top_z: float, cfg: FrontierConfig) -> list[np.ndarray]:
    """Voxel indices (N_i, 3) of each connected cluster of surface voxels off the table."""
    from scipy import ndimage

    band = cfg.surface_band_voxels * grid.voxel / grid.sdf_trunc
    surface = (grid.weight > 0) & (np.abs(grid.tsdf) < band)
    r = grid.tsdf.shape[2]
    z = grid.origin[2] + (np.arange(r) + 0.5) * grid.voxel
    surface &= (z > table_top_z + cfg.table_band)[None, None, :]
    labels, n = ndimage.label(surface, structure=np.ones((3, 3, 3), dtype=bool))
    if n == 0:
        return []
    index = np.argwhere(labels > 0)
    ids = labels[index[:, 0], index[:, 1], index[:, 2]]
    order = np.argsort(ids, kind="stable")
    index, ids = index[order], ids[order]
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    groups = np.split(index, starts[1:])
    return [g for g in groups if len(g) >= cfg.min_cluster_voxels]


def fit_box(points: np.ndarray, pad: float) -> OccluderBox:
    """Gravity-aligned box of ``points`` (N, 3): yaw from the xy principal axes, grown by ``pad``."""
    xy = points[:, :2] - points[:, :2].mean(axis=0)
    if len(points) > 2 and np.ptp(xy, axis=0).max() > 0:
        _, vecs = np.linalg.eigh(xy.T @ xy)
        u = vecs[:, -1]
    else:
        u = np.array([1.0, 0.0])
    axes = np.array([[u[0], -u[1], 0.0], [u[1], u[0], 0.0], [0.0, 0.0, 1.0]])
    local = points @ axes
    lo, hi = local.min(axis=0) - pad, local.max(axis=0) + pad
    return OccluderBox(axes @ ((lo + hi) / 2), axes, (hi - lo) / 2, len(points))


def first_box_hit(eye: np.ndarray, points: np.ndarray, boxes: list[OccluderBox]) -> np.ndarray:
    """Per point (N,) the index of the box the segment ``eye`` -> point crosses first
    (nearest the eye), -1 where it crosses none (slab test in each box frame)."""
    n = len(points)
    best = np.full(n, np.inf)
    hit = np.full(n, -1, dtype=np.int64)
    for b, box in enumerate(boxes):
        p0 = box.local(eye)
        d = box.local(points) - p0
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(np.abs(d) > 1e-12, 1.0 / d, np.inf)
            t1 = (-box.half - p0) * inv
            t2 = (box.half - p0) * inv
        # an axis the segment runs parallel to: inside its slab for any t, or never
        parallel = ~np.isfinite(inv)
        inside = np.abs(p0) <= box.half
        t_lo = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
        t_hi = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
        t_in, t_out = t_lo.max(axis=1), t_hi.min(axis=1)
        crosses = (t_in <= t_out) & (t_out >= 0.0) & (t_in <= 1.0)
        t_in = np.maximum(t_in, 0.0)
        better = crosses & (t_in < best)
        best[better], hit[better] = t_in[better], b
    return hit


def detect_frontiers(grid: VoxelGrid, eye: np.ndarray, table_top_z: float, focus: np.ndarray,
                     cfg: FrontierConfig | None = None) -> Frontiers:
    """Occluder boxes and the Gaussians of the space they hide from ``eye`` (3,) near ``focus`` (3,)."""
    cfg = cfg or FrontierConfig()
    eye = np.asarray(eye, dtype=np.float64)
    focus = np.asarray(focus, dtype=np.float64)
    boxes = [fit_box(grid.centres(c), grid.voxel / 2) for c in surface_clusters(grid, table_top_z, cfg)]
    unknown = np.argwhere(grid.weight <= 0)
    centres = grid.centres(unknown)
    height = centres[:, 2] - table_top_z
    keep = (height > grid.voxel) & (height < cfg.max_height)
    keep &= np.linalg.norm(centres - focus, axis=1) < cfg.focus_radius
    centres = centres[keep]
    regions: list[OccludedRegion] = []
    if boxes and len(centres):
        interior = np.zeros(len(centres), dtype=bool)
        for box in boxes:
            interior |= box.signed_distance(centres) < grid.voxel
        centres = centres[~interior]
        hit = first_box_hit(eye, centres, boxes)
        for b in range(len(boxes)):
            mine = centres[hit == b]
            if len(mine) < cfg.min_region_voxels:
                continue
            cov = np.cov(mine.T) + np.eye(3) * grid.voxel ** 2
            regions.append(OccludedRegion(mine.mean(axis=0), cov, len(mine), b))
        regions.sort(key=lambda r: -r.n_voxels)
        regions = regions[:cfg.max_regions]
    return Frontiers(boxes, regions, eye)
