"""Cover the observation: grow and shift each twin object until it holds its observed points.

Seen from above, an object's visible surface (a can's lid, a bowl's rim and inside, a mug's
rim and handle) spans its whole footprint, so the depth gives a *lower bound* on where the
object is: every point measured on it must lie inside its twin. The pose network's boxes
break that bound often (on the 30 twin-grasp test scenes the shipped network's twin
objects were a median 0.73 of the true width, centres 12 mm off, mug handles 104 degrees
off), and a grasp planned on a too-small or shifted twin closes beside the real object
(``slipped``). :func:`cover_observations` mends that without trusting any learned
quantity (one pass; 0.22 s per object on the 30 scenes, on 2 CPU cores, mostly the mug
yaw search):

1. **Observed points**: every view's valid depth pixels more than ``min_height_m`` above the
   fitted table plane, in the world frame, on a ``voxel_m`` grid (voxel centres).
2. **Attribution**: Open3D DBSCAN (``cluster_eps_m``) groups the voxels into connected
   blobs. A blob goes to the twin objects whose footprint (the table projection of the
   box), grown by ``attach_m``, it touches, or whose centre lies inside its convex hull
   (a bowl seen from above is a ring around a too-small twin); a blob touching several is
   split, each voxel to the object whose footprint is nearest (ties: nearest centre); voxels farther than
   ``max_reach_m`` from their object's footprint are dropped (another, unexplained object).
3. **Mug yaw** (mugs only; the network cannot see a handle's side reliably): the matched
   model's footprint (its surface samples seen from above) is rasterised on the voxel grid
   for every yaw (steps of ``mug_yaw_step_deg``) and slid over shifts within
   ``mug_max_shift_m``; the yaw and shift kept are those with the fewest observed cells
   outside the footprint plus ``free_space_weight`` times the footprint cells where the
   camera saw bare table (points within ``table_band_m`` of the plane). The handle is what
   tells the yaws apart.
4. **Cover**: in the object's own horizontal axes (canonical x and z projected on the
   table) the robust range of its points (``percentile`` to ``100 - percentile``) must lie
   inside the box: a range longer than the box grows the box to it (at most by
   ``max_growth``), a shorter one shifts the box just enough to contain it (at most
   ``max_shift_m`` in all). Bottles, bowls and cans are round: one growth factor for both
   horizontal axes. Nothing shrinks across: an observation bounds the object from inside.
   The height is raised, when the box is lower, to the highest level that the points over
   the box's own footprint (for round classes its disc; grown by ``attach_m``) hold up as a
   top: points within ``top_band_m`` below it spread over ``top_spread`` of the box both
   ways (a lid or a rim does; a taller neighbour's side at one edge does not; a bottle's
   narrow cap would not either, so a bottle rises to its points' top); a box taller
   than all its points' top by more than ``height_slack_m`` is lowered to it (from above,
   the top is seen; measured on the 30 twin-grasp scenes with all views fused, a 15 mm slack
   left 31 of 211 twin objects 10-15 mm too tall, and a grasp planned at a twin's rim then
   closes above the real one). The height's scale stays within ``max_anisotropy`` times the
   width's (a stray box given a tall neighbour's points would become a tower that falls in
   the twin). Matching stretches any model of the class to the network's box, so a tall
   can may have come out as a squat can model stretched 5 times in height; when the box
   the points ask for breaks that bound, the object first moves to the model of its class
   (among ``candidates``, the matcher's set) whose height over width is nearest the box's,
   same box (measured top-down on the 30 twin-grasp scenes before this: the bound had
   squashed 34 of the 59 twin objects that stood more than 10 mm below their real tops,
   every one of the 17 such cans).
5. The object is set back on the plane (:func:`recon.support.rest_on_plane`).

Objects are first set upright (the smallest rotation taking canonical y to world up, as
the refinement would); those tilted more than ``max_tilt_deg`` are left alone (a lying
object's box axes are not the table's). Each object's record says what changed
(``shift_mm``, ``growth``, ``yaw_change_deg``, ``voxels``) or why nothing did.

Frames: world z up, metres; the camera poses are ``T_world_from_cv`` (OpenCV camera).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from data.conventions import (
    ALWAYS_SYMMETRIC_CLASS_IDS,
    CATEGORY_IDS,
    backproject,
    quat_wxyz_from_matrix,
    rot_z,
    tilt_deg,
)
from recon.recover import convex_hull_xy, footprint, voxel_means

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from data.objects.model import ObjectModel
    from data.scene_spec import PlacedObject
    from recon.support import TablePlane


@dataclass(frozen=True)
class CoverConfig:
    """Settings of :func:`cover_observations` (metres unless noted; see the module docstring).

    ``enabled``: False keeps the matched boxes (the thesis's pipeline). ``min_height_m``,
    ``voxel_m``, ``cluster_eps_m``, ``attach_m``, ``max_reach_m``, ``max_shift_m``: steps 1,
    2 and 4 of the module docstring. ``percentile``: the robust range of an object's points runs from this percentile to
    ``100 - percentile`` (per axis); ``min_voxels``: objects with fewer attributed voxels
    are left alone; ``max_growth``: bound on each axis' growth factor (dimensionless);
    ``edge_margin_m``: added to each end of that range (voxel centres lie up to half a voxel
    inside the surface); ``height_slack_m``: a twin taller than its points' top by more
    than this is lowered to it (raising uses only the points over the box's own footprint,
    grown by ``attach_m``); ``table_band_m``: points this close to the plane are table
    seen from the camera (free space above it); ``mug_yaw_step_deg``: spacing of the mug yaws tried (degrees);
    ``mug_max_shift_m``: bound on the mug's shift during that search; ``free_space_weight``:
    cost of a model footprint cell on seen table against a missed observed cell;
    ``max_tilt_deg``: objects tilted up to this are first set upright, those tilted more are
    left alone (degrees); ``max_anisotropy``: the height's scale factor over the model is at
    most this times the larger horizontal one (dimensionless). ``top_band_m``,
    ``top_spread``: a height the box is raised to must be held up by points within this band
    below it spreading over this fraction of the box along both horizontal axes
    (:func:`supported_top`).
    """

    enabled: bool = True
    min_height_m: float = 0.012
    voxel_m: float = 0.004
    cluster_eps_m: float = 0.01
    attach_m: float = 0.01
    max_reach_m: float = 0.05
    percentile: float = 1.0
    edge_margin_m: float = 0.002
    min_voxels: int = 12
    max_growth: float = 4.0
    height_slack_m: float = 0.004
    max_shift_m: float = 0.04
    table_band_m: float = 0.006
    mug_yaw_step_deg: float = 15.0
    mug_max_shift_m: float = 0.02
    free_space_weight: float = 1.0
    max_tilt_deg: float = 45.0
    max_anisotropy: float = 2.0
    top_band_m: float = 0.008
    top_spread: float = 0.5

    def __post_init__(self) -> None:
        for name in ("min_height_m", "voxel_m", "cluster_eps_m", "max_reach_m", "max_shift_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"CoverConfig.{name} must be positive, got {getattr(self, name)!r}")
        if not 0 <= self.percentile < 50:
            raise ValueError(f"CoverConfig.percentile must be in [0, 50), got {self.percentile!r}")
        if not self.max_anisotropy >= 1:
            raise ValueError(f"CoverConfig.max_anisotropy must be >= 1, got {self.max_anisotropy!r}")
        if not self.top_band_m > 0 or not 0 <= self.top_spread <= 1:
            raise ValueError(f"CoverConfig: top_band_m must be positive and top_spread in [0, 1], got "
                             f"{self.top_band_m!r}, {self.top_spread!r}")
        if not self.max_growth >= 1:
            raise ValueError(f"CoverConfig.max_growth must be >= 1, got {self.max_growth!r}")
        if not (isinstance(self.min_voxels, int) and self.min_voxels >= 1):
            raise ValueError(f"CoverConfig.min_voxels must be an integer >= 1, got {self.min_voxels!r}")
        for name in ("attach_m", "mug_max_shift_m", "free_space_weight", "edge_margin_m", "height_slack_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"CoverConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 < self.mug_yaw_step_deg <= 180 or not 0 < self.table_band_m < self.min_height_m:
            raise ValueError("CoverConfig: mug_yaw_step_deg in (0, 180] and 0 < table_band_m < min_height_m needed")


@dataclass(frozen=True)
class DepthObservation:
    """One view's depth (metres, 0 or non-finite: none), intrinsics (3, 3) and ``T_world_from_cv``."""

    depth: np.ndarray
    intrinsics: np.ndarray
    camera_pose: np.ndarray


def observed_voxels(views: list[DepthObservation], plane: TablePlane, cfg: CoverConfig
                    ) -> tuple[np.ndarray, np.ndarray]:
    """((n, 3) world centres of the ``voxel_m`` voxels holding points more than
    ``min_height_m`` above the plane, (m, 2) xy centres of the cells where the table itself
    was seen (points within ``table_band_m`` of it)), from every view."""
    world, table = [], []
    for v in views:
        depth = np.asarray(v.depth, dtype=np.float32)
        valid = np.isfinite(depth) & (depth > 0)
        cam = backproject(np.where(valid, depth, 0), v.intrinsics)[valid].astype(np.float64)
        T = np.asarray(v.camera_pose, dtype=np.float64)
        pts = cam @ T[:3, :3].T + T[:3, 3]
        h = plane.signed_distance(pts)
        world.append(pts[h > cfg.min_height_m])
        table.append(pts[np.abs(h) < cfg.table_band_m, :2])
    above = np.concatenate(world) if world else np.zeros((0, 3))
    seen = np.concatenate(table) if table else np.zeros((0, 2))
    return voxel_means(above, cfg.voxel_m)[0], voxel_means(seen, cfg.voxel_m)[0]


def polygon_distance(xy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(n,) distance (m) of points (n, 2) to a convex counter-clockwise polygon (k, 2); 0 inside."""
    if len(poly) < 3:
        return np.full(len(xy), np.inf)
    a, b = poly, np.roll(poly, -1, axis=0)
    edge = b - a  # (k, 2)
    rel = xy[:, None, :] - a[None]  # (n, k, 2)
    cross = edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0]
    inside = np.all(cross >= 0, axis=1)
    t = np.clip(np.einsum("nkd,kd->nk", rel, edge) / np.maximum((edge**2).sum(1), 1e-12), 0.0, 1.0)
    nearest = a[None] + t[..., None] * edge[None]
    dist = np.linalg.norm(xy[:, None, :] - nearest, axis=2).min(axis=1)
    return np.where(inside, 0.0, dist)


def attribute_voxels(voxels: np.ndarray, footprints: list[np.ndarray], centres: np.ndarray,
                     cfg: CoverConfig) -> list[np.ndarray]:
    """Per object, the indices into ``voxels`` attributed to it (see the module docstring)."""
    import open3d as o3d

    out: list[list[np.ndarray]] = [[] for _ in footprints]
    if len(voxels) == 0 or not footprints:
        return [np.zeros(0, dtype=np.int64) for _ in footprints]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(voxels))
    labels = np.asarray(pcd.cluster_dbscan(eps=cfg.cluster_eps_m, min_points=3, print_progress=False))
    xy = voxels[:, :2]
    dist = np.stack([polygon_distance(xy, p) for p in footprints], axis=1)  # (n, objects)
    to_centre = np.linalg.norm(xy[:, None, :] - centres[None, :, :2], axis=2)
    for label in range(int(labels.max()) + 1 if len(labels) else 0):
        idx = np.nonzero(labels == label)[0]
        touches = (dist[idx] <= cfg.attach_m).any(axis=0)
        hull = convex_hull_xy(xy[idx])
        if len(hull) >= 3:  # a ring (a bowl seen from above) around a too-small twin touches it too
            touches |= polygon_distance(centres[:, :2], hull) == 0
        touched = np.nonzero(touches)[0]
        if len(touched) == 0:
            continue
        d = dist[np.ix_(idx, touched)]
        # the nearest footprint; between footprints that both hold the voxel, the nearer centre
        owner = np.argmin(d + 1e-3 * to_centre[np.ix_(idx, touched)], axis=1)
        reach = d[np.arange(len(idx)), owner] <= cfg.max_reach_m
        for k, obj in enumerate(touched):
            out[obj].append(idx[(owner == k) & reach])
    return [np.concatenate(o) if o else np.zeros(0, dtype=np.int64) for o in out]


def _horizontal_axes(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit world xy directions (2,) of canonical x and of canonical z (made orthogonal to it)."""
    u = R[:2, 0] / max(np.linalg.norm(R[:2, 0]), 1e-9)
    v = np.array([-u[1], u[0]])
    return u, (v if float(v @ R[:2, 2]) >= 0 else -v)


def _cover_axis(lo: float, hi: float, extent: float, max_growth: float) -> tuple[float, float]:
    """(growth factor, centre shift) so that the interval ``[-extent/2, extent/2]`` covers
    ``[lo, hi]`` (all in metres along one axis, the box centre at 0)."""
    f = min(max((hi - lo) / extent, 1.0), max_growth)
    half = f * extent / 2
    shift = float(np.clip(0.0, hi - half, lo + half)) if hi - lo <= 2 * half else (lo + hi) / 2
    return f, shift


def supported_top(heights: np.ndarray, xy: np.ndarray, axes: tuple[np.ndarray, np.ndarray],
                  size: tuple[float, float], cfg: CoverConfig) -> float:
    """The highest height (m above the plane) that the points hold up as an object's top.

    Levels are tried from the points' ``100 - percentile`` height down, a voxel at a time;
    the first whose points (within ``top_band_m`` below it) spread over at least
    ``top_spread`` of the box's ``size`` along both horizontal ``axes`` (xy relative to the
    box centre) gives the 90th percentile of those points' heights. A lid, or a rim seen as
    a ring, spans the footprint; the side of a taller neighbour leaning into it, a sliver at
    one edge, does not. 0 when no level qualifies."""
    if len(heights) == 0:
        return 0.0
    ru, rv = xy @ axes[0], xy @ axes[1]
    level = float(np.percentile(heights, 100.0 - cfg.percentile))
    while level > 0:
        band = (heights <= level) & (heights > level - cfg.top_band_m)
        if band.sum() >= 3 and np.ptp(ru[band]) >= cfg.top_spread * size[0] and np.ptp(rv[band]) >= cfg.top_spread * size[1]:
            # the band's own top, not the level: a few stray points above the top lie in it too
            return float(np.percentile(heights[band], 90.0))
        level -= cfg.voxel_m
    return 0.0


def _raster(xy: np.ndarray, origin: np.ndarray, size: float, shape: tuple[int, int]) -> np.ndarray:
    """Boolean grid (shape) of the cells (``size`` metres, lower corner ``origin``) holding points (n, 2)."""
    grid = np.zeros(shape, dtype=bool)
    ij = np.floor((xy - origin) / size).astype(np.int64)
    ok = np.all((ij >= 0) & (ij < np.array(shape)), axis=1)
    grid[ij[ok, 0], ij[ok, 1]] = True
    return grid


def register_footprint(R: np.ndarray, points_canonical: np.ndarray, observed_xy: np.ndarray,
                       table_xy: np.ndarray, cfg: CoverConfig) -> tuple[float, np.ndarray]:
    """(yaw change (rad, about world up), xy shift (2,) metres) that best lay a model's
    footprint over the observed cells (see the module docstring, step 3).

    ``R`` the object's rotation (world from canonical); ``points_canonical`` (k, 3) its
    model's surface samples, already scaled (metres, about the box centre); the object's
    centre is the origin of ``observed_xy`` (n, 2) and ``table_xy`` (m, 2).
    """
    from scipy.ndimage import binary_dilation

    cell = cfg.voxel_m
    steps = int(round(cfg.mug_max_shift_m / cell))
    reach = float(np.linalg.norm(points_canonical, axis=1).max()) + cfg.mug_max_shift_m + 2 * cell
    n = int(math.ceil(2 * reach / cell))
    origin = np.array([-reach, -reach])
    observed = _raster(observed_xy, origin, cell, (n, n))
    table = _raster(table_xy, origin, cell, (n, n)) & ~observed
    pad = steps
    obs_p = np.pad(observed, pad)
    tab_p = np.pad(table, pad)
    n_obs = int(observed.sum())
    best = (math.inf, 0.0, np.zeros(2))
    for yaw in np.deg2rad(np.arange(0.0, 360.0, cfg.mug_yaw_step_deg)):
        foot_xy = (points_canonical @ (rot_z(float(yaw)) @ R).T)[:, :2]
        foot = binary_dilation(_raster(foot_xy, origin, cell, (n, n)))
        turn = abs(math.remainder(float(yaw), 2 * math.pi))
        for di in range(-steps, steps + 1):
            for dj in range(-steps, steps + 1):
                # the footprint moved by (di, dj) cells against the observation
                o = obs_p[pad + di:pad + di + n, pad + dj:pad + dj + n]
                t = tab_p[pad + di:pad + di + n, pad + dj:pad + dj + n]
                cost = (n_obs - int((o & foot).sum())) + cfg.free_space_weight * int((t & foot).sum())
                # ties: the smaller turn, then the smaller shift
                key = cost + 1e-3 * turn + 1e-4 * (di * di + dj * dj)
                if key < best[0]:
                    best = (key, float(math.remainder(float(yaw), 2 * math.pi)), np.array([di, dj]) * cell)
    return best[1], best[2]


def aspect(extents: np.ndarray) -> float:
    """Height over the larger horizontal extent of a canonical box (x, y up, z)."""
    return float(extents[1] / max(extents[0], extents[2]))


def proportioned_model(box: np.ndarray, models: Sequence[ObjectModel]) -> ObjectModel:
    """The model of ``models`` whose canonical height over width is nearest (in ratio) to
    that of ``box`` (canonical extents, metres): the one its box needs least stretched."""
    want = math.log(aspect(box))
    return min(models, key=lambda m: abs(math.log(aspect(m.extents)) - want))


def refit_model(obj: PlacedObject, model: ObjectModel, box: np.ndarray) -> PlacedObject:
    """``obj`` on ``model`` instead of its own, scaled per axis to the canonical ``box``
    (metres): same pose and box, other mesh (``scale`` the geometric mean, as matching sets it)."""
    ratio = np.asarray(box, dtype=np.float64) / np.asarray(model.extents, dtype=np.float64)
    g = float(np.prod(ratio) ** (1.0 / 3.0))
    return replace(obj, model_id=model.model_id, scale=g, extents_scale=tuple(float(r) for r in ratio / g))


def cover_object(obj: PlacedObject, extents: np.ndarray, points: np.ndarray, plane: TablePlane,
                 cfg: CoverConfig, model_points: np.ndarray | None = None,
                 table_xy: np.ndarray | None = None, alternatives: Sequence[ObjectModel] = ()
                 ) -> tuple[PlacedObject, dict]:
    """``obj`` (its model's canonical ``extents``, metres) grown, shifted and, for a mug,
    turned to cover ``points`` (world, (n, 3)); the object and a record of what changed.

    ``model_points`` (k, 3) the model's canonical surface samples and ``table_xy`` (m, 2)
    the world cells where bare table was seen turn a mug (step 3); without them it keeps
    its yaw. ``alternatives``: the models of the object's class it may move to when the
    covering box is too tall for its own model's proportions (step 4); none: it keeps its
    model and the box is held to ``max_anisotropy``.
    """
    R = np.asarray(obj.pose)[:3, :3]
    if len(points) < cfg.min_voxels:
        return obj, {"changed": False, "reason": f"{len(points)} observed voxels (< {cfg.min_voxels})"}
    xy = points[:, :2]
    centre = np.asarray(obj.position[:2], dtype=np.float64)
    yaw_change, shift = 0.0, np.zeros(2)
    if obj.category == "mug" and model_points is not None and table_xy is not None:
        near = np.linalg.norm(table_xy - centre, axis=1) < 0.3
        yaw_change, shift = register_footprint(R, np.asarray(obj.mesh_scale) * model_points, xy - centre,
                                               table_xy[near] - centre, cfg)
        R = rot_z(yaw_change) @ R
    u, v = _horizontal_axes(R)
    mesh = np.asarray(extents, dtype=np.float64) * np.asarray(obj.mesh_scale, dtype=np.float64)
    local = xy - (centre + shift)
    q = (cfg.percentile, 100.0 - cfg.percentile)
    m = cfg.edge_margin_m
    lo_u, hi_u = np.percentile(local @ u, q) + (-m, m)
    lo_v, hi_v = np.percentile(local @ v, q) + (-m, m)
    f_u, s_u = _cover_axis(lo_u, hi_u, mesh[0], cfg.max_growth)
    f_v, s_v = _cover_axis(lo_v, hi_v, mesh[2], cfg.max_growth)
    if CATEGORY_IDS[obj.category] in ALWAYS_SYMMETRIC_CLASS_IDS:  # round: one horizontal factor
        f_u = f_v = max(f_u, f_v)
        _, s_u = _cover_axis(lo_u, hi_u, f_u * mesh[0], 1.0)
        _, s_v = _cover_axis(lo_v, hi_v, f_v * mesh[2], 1.0)
    shift = shift + s_u * u + s_v * v
    if np.linalg.norm(shift) > cfg.max_shift_m:
        shift *= cfg.max_shift_m / np.linalg.norm(shift)
    heights = plane.signed_distance(points)
    top = float(np.percentile(heights, 100.0 - cfg.percentile))
    # Raised only to a top that the points over the box's own footprint (before this cover,
    # grown by attach_m) hold up across it: a blob split between neighbours hands this object
    # some of a taller neighbour's points at its edge, and those would raise it to the
    # neighbour's height.
    if CATEGORY_IDS[obj.category] in ALWAYS_SYMMETRIC_CLASS_IDS:  # round: the disc, not its box's corners
        own = np.linalg.norm(xy - centre, axis=1) <= max(mesh[0], mesh[2]) / 2 + cfg.attach_m
    else:
        own = polygon_distance(xy, footprint(R, np.asarray(obj.position, dtype=np.float64), mesh)) <= cfg.attach_m
    if own.sum() < cfg.min_voxels:
        own_top = 0.0
    elif obj.category == "bottle":  # its top is a cap, narrow for its box: the points' top
        own_top = float(np.percentile(heights[own], 100.0 - cfg.percentile))
    else:
        own_top = supported_top(heights[own], local[own], (u, v), (mesh[0], mesh[2]), cfg)
    # From above an object's top is in view: a twin more than height_slack_m taller than all
    # its points is too tall (the one direction in which a box may shrink).
    f_h = (own_top / mesh[1] if own_top > mesh[1] else
           top / mesh[1] if top < mesh[1] - cfg.height_slack_m else 1.0)
    f_h = float(np.clip(f_h, 1.0 / cfg.max_growth, cfg.max_growth))
    # A box far taller for its width than its model (a stray detection given a neighbour's
    # points: measured in the demo, a mug 2.7 times its model's height that fell over in every
    # twin attempt) is held to max_anisotropy; this may lower it below its points' top.
    es = np.asarray(obj.extents_scale, dtype=np.float64) * obj.scale
    swapped_from = None
    if f_h * es[1] > cfg.max_anisotropy * max(es[0] * f_u, es[2] * f_v) and alternatives:
        # The box the points ask for is too tall for this model's proportions (matching
        # rescales any model of the class to the network's box, a squat can included): take
        # the class's model whose proportions fit that box before holding it to the bound.
        model = proportioned_model(mesh * np.array([f_u, f_h, f_v]), alternatives)
        if model.model_id != obj.model_id:
            swapped_from = obj.model_id
            obj = refit_model(obj, model, mesh)  # the same box on the other model
            es = np.asarray(obj.extents_scale, dtype=np.float64) * obj.scale
    width_factor = max(es[0] * f_u, es[2] * f_v)
    f_h = min(f_h, cfg.max_anisotropy * width_factor / es[1])
    growth = (float(f_u), float(f_h), float(f_v))
    changed = bool(np.linalg.norm(shift) > 1e-4 or max(abs(g - 1.0) for g in growth) > 1e-3 or yaw_change != 0.0
                   or swapped_from is not None)
    record = {"changed": changed, "voxels": int(len(points)), "shift_mm": round(1000 * float(np.linalg.norm(shift)), 2),
              "growth": [round(g, 4) for g in growth], "yaw_change_deg": round(math.degrees(yaw_change), 2)}
    if swapped_from is not None:
        record["model_swap"] = {"from": swapped_from, "to": obj.model_id}
    if not changed:
        return obj, record
    x, y = centre + shift
    placed = replace(obj, position=(float(x), float(y), obj.position[2]),
                     quaternion=tuple(float(c) for c in quat_wxyz_from_matrix(R)),
                     extents_scale=tuple(float(e) * g for e, g in zip(obj.extents_scale, growth, strict=True)))
    return placed, record


def upright(obj: PlacedObject, max_tilt_deg: float) -> PlacedObject:
    """``obj`` turned upright about its box centre (the smallest rotation taking canonical y to
    world up, as :mod:`recon.refine` turns it later) when it is tilted at most ``max_tilt_deg``."""
    from recon.refine import upright_rotation

    R = np.asarray(obj.pose)[:3, :3]
    angle = tilt_deg(R)
    if angle == 0.0 or angle > max_tilt_deg:
        return obj
    return replace(obj, quaternion=tuple(float(c) for c in quat_wxyz_from_matrix(upright_rotation(R)[0])))


def cover_observations(placed: list[PlacedObject], views: list[DepthObservation], plane: TablePlane,
                       db: ObjectDatabase, cfg: CoverConfig, clearance_m: float,
                       candidates: Callable[[str], Sequence[ObjectModel]] | None = None
                       ) -> tuple[list[PlacedObject], list[dict]]:
    """Every object of ``placed`` made to cover its observed points (module docstring); the
    new objects (same order, resting on ``plane``) and one record per object.

    ``candidates(category)``: the models an object of that class may be moved to (the
    matcher's model set); None keeps every object's model."""
    from recon.support import rest_on_plane

    if not placed:
        return [], []
    placed = [upright(o, cfg.max_tilt_deg) for o in placed]
    models = [db.get(o.category, o.model_id) for o in placed]
    boxes = [(np.asarray(o.pose)[:3, :3], np.asarray(o.position), np.asarray(m.extents) * np.asarray(o.mesh_scale))
             for o, m in zip(placed, models, strict=True)]
    footprints = [footprint(R, c, e) for R, c, e in boxes]
    voxels, table_xy = observed_voxels(views, plane, cfg)
    owned = attribute_voxels(voxels, footprints, np.array([c for _, c, _ in boxes]), cfg)
    out, records = [], []
    for obj, model, idx in zip(placed, models, owned, strict=True):
        if tilt_deg(np.asarray(obj.pose)[:3, :3]) > 1.0:
            out.append(obj)
            records.append({"changed": False, "reason": f"tilted more than {cfg.max_tilt_deg} deg: not set upright"})
            continue
        samples = model.surface_points()[0] if obj.category == "mug" else None
        alternatives = candidates(obj.category) if candidates is not None else ()
        new, rec = cover_object(obj, model.extents, voxels[idx], plane, cfg, samples, table_xy, alternatives)
        if new.model_id != obj.model_id:
            model = db.get(new.category, new.model_id)
        new = rest_on_plane(new, model, plane, clearance_m)  # grown, or only set upright
        out.append(new)
        records.append(rec)
    return out, records


__all__ = ["CoverConfig", "DepthObservation", "cover_observations", "cover_object", "attribute_voxels",
           "observed_voxels", "register_footprint", "polygon_distance", "supported_top", "proportioned_model",
           "refit_model", "aspect"]
