"""Antipodal grasp proposals on a point cloud with normals (thesis 2.3.1-2.3.2, 4.3).

Pipeline (after Tedrake, *Robotic Manipulation*, clutter chapter):

1. :func:`preprocess_cloud`: 5 mm voxels, normals estimated by Open3D from the
   neighbours within ``normal_radius`` and oriented (towards the viewpoints, or by
   Open3D's consistent-tangent-plane propagation).
2. :class:`AntipodalSampler`: sample a point of the target with its (outward) normal;
   the gripper's closing axis y is the normal; try ``num_rolls`` approach directions z
   about it; place the gripper so that the point sits just inside the +y finger; crop
   the cloud to the region between the fingers and re-centre the gripper along y on the
   cropped points; reject poses where the open gripper (:mod:`grasp.gripper` boxes)
   collides with the cloud or goes below the table, poses with too few points between
   the fingers and grasps wider than ``max_width``.
3. Cost (lower is better), selectable with ``AntipodalConfig.cost``:

   * ``"between_fingers"``, thesis Eq. 2.1: ``-sum_i (n_i . y)^2`` over **all** points
     between the fingers;
   * ``"contact_patch"``, the correction of thesis 4.3: the same sum over the points
     the finger pads touch when closing (in the pad's x-z window, within
     ``contact_depth`` of the first point met by each pad), so that points elsewhere
     between the fingers (a mug handle, Figure 2.7) do not make a poor grasp look good.

Everything is vectorised over (seed, roll) pairs: the neighbourhood of each seed is
queried once from a KD-tree, and the roll only rotates the approach axis about the
closing axis, so point coordinates in each candidate's frame are two multiply-adds.

Frames: world (z up, m); grasp poses are TCP frames (z approach, y closing axis).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from grasp.gripper import PANDA_GRIPPER, GripperGeometry

CostVariant = Literal["between_fingers", "contact_patch"]
COST_VARIANTS: tuple[str, ...] = ("between_fingers", "contact_patch")


@dataclass(frozen=True)
class AntipodalConfig:
    """Sampler settings (metres unless noted).

    * ``voxel_size``, ``normal_radius``, ``normal_max_nn``: cloud preprocessing.
    * ``num_seeds`` points x ``num_rolls`` approach angles = candidates per call.
    * ``cost``: ``"between_fingers"`` (Eq. 2.1) or ``"contact_patch"`` (thesis 4.3).
    * ``contact_depth``: points within this distance behind a pad's first contact count as
      touching it (about one voxel plus noise).
    * ``min_points_between`` / ``min_contact_points``: fewer points means no grasp.
    * ``max_width``: widest graspable extent along the closing axis (the Panda opens 0.08).
    * ``collision_margin``: the gripper boxes are grown by this for the collision test.
    * ``table_clearance``: the lowest point of the gripper must stay this far above the
      table; ``table_point_tolerance``: cloud points this close above the table are table.
    * ``seed``: of the numpy generator picking seeds and roll phases.
    """

    voxel_size: float = 0.005
    normal_radius: float = 0.015
    normal_max_nn: int = 30
    num_seeds: int = 64
    num_rolls: int = 8
    cost: CostVariant = "contact_patch"
    contact_depth: float = 0.006
    min_points_between: int = 5
    min_contact_points: int = 2
    max_width: float = 0.08
    collision_margin: float = 0.002
    table_clearance: float = 0.005
    table_point_tolerance: float = 0.004
    seed: int = 0

    def __post_init__(self) -> None:
        if self.cost not in COST_VARIANTS:
            raise ValueError(f"AntipodalConfig.cost must be one of {COST_VARIANTS}, got {self.cost!r}")
        for name in ("voxel_size", "normal_radius", "contact_depth", "max_width"):
            if not getattr(self, name) > 0:
                raise ValueError(f"AntipodalConfig.{name} must be positive, got {getattr(self, name)!r}")
        for name in ("num_seeds", "num_rolls", "normal_max_nn", "min_points_between", "min_contact_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"AntipodalConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("collision_margin", "table_clearance", "table_point_tolerance"):
            if getattr(self, name) < 0:
                raise ValueError(f"AntipodalConfig.{name} must be >= 0, got {getattr(self, name)!r}")


@dataclass
class GraspCandidate:
    """A ranked grasp: ``pose_world`` (4, 4) TCP frame, ``width`` (m) of the points
    between the fingers along y, ``cost`` of the selected variant, ``n_contact_points``
    on the pads, ``n_between_points`` between the fingers, and both costs."""

    pose_world: np.ndarray
    width: float
    cost: float
    n_contact_points: int
    n_between_points: int = 0
    cost_between_fingers: float = 0.0
    cost_contact_patch: float = 0.0


@dataclass
class GraspEvaluation:
    """:func:`evaluate_grasp` of one fixed pose (no re-centring)."""

    collides: bool
    below_table: bool
    width: float
    n_between_points: int
    n_contact_points: int
    cost_between_fingers: float
    cost_contact_patch: float
    valid: bool = field(default=False)


# ============================================================================ preprocessing


def _check_cloud(points: np.ndarray, normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain NaN or inf")
    if normals is None:
        return p, None
    n = np.asarray(normals, dtype=np.float64)
    if n.shape != p.shape:
        raise ValueError(f"normals must have the shape of points {p.shape}, got {n.shape}")
    norm = np.linalg.norm(n, axis=1)
    if not np.all(np.isfinite(n)) or np.any(norm < 1e-9):
        raise ValueError("normals contain NaN, inf or zero vectors")
    return p, n / norm[:, None]


def voxel_downsample(points: np.ndarray, voxel_size: float, normals: np.ndarray | None = None,
                     labels: np.ndarray | None = None, viewpoints: np.ndarray | None = None,
                     ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """Average points per ``voxel_size`` cube.

    Returns (M, 3) points, (M, 3) unit normals (averaged), (M,) labels (the most common one
    in the voxel) and (M, 3) viewpoints (averaged), each None when not given; voxels come
    in lexicographic order of their integer coordinates (deterministic).
    """
    p, n = _check_cloud(points, normals)
    keys = np.floor(p / voxel_size).astype(np.int64)
    _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    m = len(counts)

    def mean(a: np.ndarray) -> np.ndarray:
        return np.stack([np.bincount(inv, a[:, k], m) for k in range(3)], axis=1) / counts[:, None]

    out = mean(p)
    out_n = None
    if n is not None:
        s = mean(n)
        norm = np.linalg.norm(s, axis=1)
        # opposite normals in one voxel (both faces of a thin wall) cancel: keep the first
        first = np.empty(m, dtype=np.int64)
        first[inv[::-1]] = np.arange(len(p))[::-1]
        weak = norm < 1e-6
        s[weak] = n[first[weak]]
        out_n = s / np.linalg.norm(s, axis=1, keepdims=True)
    out_l = None
    if labels is not None:
        lab = np.asarray(labels)
        if lab.shape != (len(p),):
            raise ValueError(f"labels must have shape ({len(p)},), got {lab.shape}")
        values, lab_idx = np.unique(lab, return_inverse=True)
        votes = np.zeros((m, len(values)), dtype=np.int64)
        np.add.at(votes, (inv, lab_idx.reshape(-1)), 1)
        out_l = values[votes.argmax(axis=1)]
    out_v = None
    if viewpoints is not None:
        out_v = mean(_per_point_viewpoints(viewpoints, len(p)))
    return out, out_n, out_l, out_v


def _per_point_viewpoints(viewpoints: np.ndarray, n: int) -> np.ndarray:
    v = np.asarray(viewpoints, dtype=np.float64)
    if v.shape == (3,):
        v = np.broadcast_to(v, (n, 3))
    if v.shape != (n, 3) or not np.all(np.isfinite(v)):
        raise ValueError(f"viewpoints must be (3,) or (N, 3) = ({n}, 3) finite values, got shape {v.shape}")
    return v


def estimate_normals(points: np.ndarray, radius: float, max_nn: int,
                     viewpoints: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) unit normals by Open3D (PCA of the neighbours within ``radius``, at most ``max_nn``).

    ``viewpoints`` is the camera centre (3,) that saw the points, or one per point (N, 3)
    for a cloud fused from several views; each normal is flipped to face its viewpoint,
    so that observed surfaces get outward normals. Without viewpoints Open3D propagates a
    consistent orientation over the tangent-plane graph (the global sign is arbitrary).
    """
    import open3d as o3d

    p, _ = _check_cloud(points)
    if len(p) < 3:
        raise ValueError(f"need at least 3 points to estimate normals, got {len(p)}")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    if viewpoints is None:
        pcd.orient_normals_consistent_tangent_plane(min(max_nn, len(p) - 1))
        n = np.asarray(pcd.normals)
    else:
        n = np.asarray(pcd.normals)
        to_view = _per_point_viewpoints(viewpoints, len(p)) - p
        n = np.where(((n * to_view).sum(1) < 0)[:, None], -n, n)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def preprocess_cloud(points: np.ndarray, config: AntipodalConfig | None = None, normals: np.ndarray | None = None,
                     labels: np.ndarray | None = None, viewpoints: np.ndarray | None = None,
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Voxelise and give normals to a raw cloud: ((M, 3) points, (M, 3) normals, (M,) labels or None).

    Known ``normals`` (e.g. sampled from meshes) are averaged per voxel; otherwise they are
    estimated with :func:`estimate_normals`, oriented towards ``viewpoints`` ((3,), or
    (N, 3) per point, averaged per voxel like the points) if given. ``labels`` (N,)
    (e.g. instance ids) follow the voxels by majority.
    """
    cfg = config or AntipodalConfig()
    p, n, lab, views = voxel_downsample(points, cfg.voxel_size, normals, labels, viewpoints)
    if n is None:
        n = estimate_normals(p, cfg.normal_radius, cfg.normal_max_nn, views)
    return p, n, lab


# ============================================================================ evaluation


def _lowest_z(R: np.ndarray, t: np.ndarray, boxes: tuple) -> np.ndarray:
    """(K,) lowest world z of the union of ``boxes`` for K poses (R (K, 3, 3), t (K, 3))."""
    rz = R[:, 2, :]  # world z component of the TCP axes
    low = np.full(len(R), np.inf)
    for b in boxes:
        zc = t[:, 2] + rz @ b.centre
        low = np.minimum(low, zc - np.abs(rz) @ b.half_extents)
    return low


def evaluate_grasp(pose_world: np.ndarray, points: np.ndarray, normals: np.ndarray,
                   config: AntipodalConfig | None = None, gripper: GripperGeometry = PANDA_GRIPPER,
                   table_z: float | None = None) -> GraspEvaluation:
    """Score one TCP pose (4x4, world) against a cloud as it is, without re-centring.

    Table points (within ``table_point_tolerance`` above ``table_z``) are ignored, the
    table itself is checked analytically.
    """
    cfg = config or AntipodalConfig()
    p, n = _check_cloud(points, normals)
    T = np.asarray(pose_world, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"pose_world must be 4x4, got {T.shape}")
    if table_z is not None:
        keep = p[:, 2] >= table_z + cfg.table_point_tolerance
        p, n = p[keep], n[keep]
    R, t = T[:3, :3], T[:3, 3]
    q = (p - t) @ R
    ny2 = (n @ R[:, 1]) ** 2
    m = cfg.collision_margin
    between = gripper.closing_region().contains(q)
    collides = bool(any(b.contains(q, m).any() for b in gripper.solid_boxes()))
    pad = gripper.pad_region().contains(q)
    contact = np.zeros(len(q), dtype=bool)
    if pad.any():
        y = q[:, 1]
        contact = pad & ((y >= y[pad].max() - cfg.contact_depth) | (y <= y[pad].min() + cfg.contact_depth))
    width = float(q[between, 1].max() - q[between, 1].min()) if between.any() else 0.0
    below = False
    if table_z is not None:
        low = _lowest_z(R[None], t[None], gripper.solid_boxes())[0]
        below = bool(low < table_z + cfg.table_clearance)
    ev = GraspEvaluation(collides, below, width, int(between.sum()), int(contact.sum()),
                         -float(ny2[between].sum()), -float(ny2[contact].sum()))
    ev.valid = (not collides and not below and ev.n_between_points >= cfg.min_points_between
                and width <= cfg.max_width
                and (cfg.cost != "contact_patch" or ev.n_contact_points >= cfg.min_contact_points))
    return ev


# ============================================================================ sampling


def _perpendicular_basis(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, v), each (S, 3), with (u, v, y) right-handed orthonormal: u x v = y."""
    ref = np.where(np.abs(y[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    u = np.cross(y, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(y, u)
    return u, v


@dataclass
class CandidateBatch:
    """Every (seed, roll) candidate of one call, valid or not, as arrays over K candidates.

    ``poses`` (K, 4, 4) world TCP frames after re-centring; ``width``, ``cost_between_fingers``,
    ``cost_contact_patch`` (K,) float; ``n_between``, ``n_contact`` (K,) int; ``collides``,
    ``below_table``, ``too_wide``, ``too_few_points``, ``valid`` (K,) bool; ``seed_index``
    (K,) index of the seed point in the (table-filtered) cloud.
    """

    poses: np.ndarray
    width: np.ndarray
    n_between: np.ndarray
    n_contact: np.ndarray
    cost_between_fingers: np.ndarray
    cost_contact_patch: np.ndarray
    collides: np.ndarray
    below_table: np.ndarray
    too_wide: np.ndarray
    too_few_points: np.ndarray
    valid: np.ndarray
    seed_index: np.ndarray

    def __len__(self) -> int:
        return len(self.valid)

    def rejection_counts(self) -> dict[str, int]:
        """How many candidates each test rejected (a candidate may fail several)."""
        return {"collides": int(self.collides.sum()), "below_table": int(self.below_table.sum()),
                "too_wide": int(self.too_wide.sum()), "too_few_points": int(self.too_few_points.sum()),
                "valid": int(self.valid.sum())}

    @classmethod
    def empty(cls) -> CandidateBatch:
        z = np.zeros(0)
        b = np.zeros(0, dtype=bool)
        i = np.zeros(0, dtype=np.int64)
        return cls(np.zeros((0, 4, 4)), z, i, i, z, z, b, b, b, b, b, i)


class _Segments:
    """Per-candidate reductions over (candidate, point) pairs sorted by candidate.

    ``ids`` (M,) non-decreasing candidate index of each pair, ``n`` candidates; segments
    may be empty (their max is -inf, min +inf, sums and counts 0).
    """

    def __init__(self, ids: np.ndarray, n: int):
        self.ids = ids
        self.n = n
        self.sizes = np.bincount(ids, minlength=n)
        self.starts = np.concatenate([[0], np.cumsum(self.sizes)[:-1]])
        self.empty = self.sizes == 0

    def _reduce(self, ufunc: np.ufunc, values: np.ndarray, fill: float) -> np.ndarray:
        ext = np.append(values, fill)  # reduceat needs every start < len
        out = ufunc.reduceat(ext, np.minimum(self.starts, len(values)))
        out[self.empty] = fill
        return out

    def max(self, values: np.ndarray, sel: np.ndarray) -> np.ndarray:
        return self._reduce(np.maximum, np.where(sel, values, -np.inf), -np.inf)

    def min(self, values: np.ndarray, sel: np.ndarray) -> np.ndarray:
        return self._reduce(np.minimum, np.where(sel, values, np.inf), np.inf)

    def sum(self, values: np.ndarray) -> np.ndarray:
        return np.bincount(self.ids, weights=values, minlength=self.n)

    def count(self, sel: np.ndarray) -> np.ndarray:
        return np.bincount(self.ids[sel], minlength=self.n)


class AntipodalSampler:
    """Vectorised antipodal grasp sampling; see the module docstring."""

    def __init__(self, config: AntipodalConfig | None = None, gripper: GripperGeometry = PANDA_GRIPPER):
        self.config = config or AntipodalConfig()
        self.gripper = gripper
        if self.config.max_width > gripper.max_opening + 1e-9:
            raise ValueError(f"AntipodalConfig.max_width {self.config.max_width} exceeds the gripper's "
                             f"opening {gripper.max_opening}")

    def sample(self, points: np.ndarray, normals: np.ndarray, target_mask: np.ndarray | None = None,
               table_z: float | None = None) -> list[GraspCandidate]:
        """Ranked valid candidates (best first) from a preprocessed cloud.

        ``points``/``normals`` (N, 3) are the whole scene (every point is an obstacle);
        seeds are drawn from ``target_mask`` (N,) bool when given. ``table_z`` enables the
        table check. Deterministic for a given ``config.seed``. Ties in cost are broken by
        more contact points, then by generation order.
        """
        batch = self.propose(points, normals, target_mask, table_z)
        cost = batch.cost_between_fingers if self.config.cost == "between_fingers" else batch.cost_contact_patch
        idx = np.flatnonzero(batch.valid)
        idx = idx[np.lexsort((idx, -batch.n_contact[idx], cost[idx]))]
        return [GraspCandidate(batch.poses[k].copy(), float(batch.width[k]), float(cost[k]),
                               int(batch.n_contact[k]), int(batch.n_between[k]),
                               float(batch.cost_between_fingers[k]), float(batch.cost_contact_patch[k]))
                for k in idx]

    def propose(self, points: np.ndarray, normals: np.ndarray, target_mask: np.ndarray | None = None,
                table_z: float | None = None) -> CandidateBatch:
        """All ``num_seeds x num_rolls`` candidates with their scores and rejection reasons."""
        cfg, g = self.config, self.gripper
        p, n = _check_cloud(points, normals)
        mask = np.ones(len(p), dtype=bool) if target_mask is None else np.asarray(target_mask, dtype=bool)
        if mask.shape != (len(p),):
            raise ValueError(f"target_mask must have shape ({len(p)},), got {mask.shape}")
        if table_z is not None:
            keep = p[:, 2] >= table_z + cfg.table_point_tolerance
            p, n, mask = p[keep], n[keep], mask[keep]
        target_idx = np.flatnonzero(mask)
        if len(target_idx) == 0:
            return CandidateBatch.empty()
        rng = np.random.default_rng(cfg.seed)
        s_count = min(cfg.num_seeds, len(target_idx))
        seeds = np.sort(rng.choice(target_idx, size=s_count, replace=False))
        phases = rng.uniform(0.0, 2 * np.pi / cfg.num_rolls, size=s_count)

        from scipy.spatial import cKDTree

        half = g.max_opening / 2.0
        y_axis = n[seeds]
        u, v = _perpendicular_basis(y_axis)
        # the seed point lies just inside the +y finger; the object extends along -y
        c0 = p[seeds] - y_axis * (half - cfg.voxel_size / 2.0)
        radius = g.bounding_radius() + half + cfg.collision_margin
        neighbours = cKDTree(p).query_ball_point(c0, radius)
        lens = np.fromiter((len(x) for x in neighbours), dtype=np.int64, count=s_count)
        sop = np.repeat(np.arange(s_count), lens)  # seed of each (seed, point) pair
        idx = np.concatenate([np.asarray(x, dtype=np.int64) for x in neighbours])
        d = p[idx] - c0[sop]
        da, db, dc = (d * u[sop]).sum(1), (d * v[sop]).sum(1), (d * y_axis[sop]).sum(1)
        ny2 = ((n[idx] * y_axis[sop]).sum(1)) ** 2

        m = cfg.collision_margin
        hx, phx, phy, pad_hx = g.finger_width / 2, g.palm_half_x, g.palm_half_y, g.pad_width / 2
        boxes = g.solid_boxes()

        cols: dict[str, list[np.ndarray]] = {k: [] for k in (
            "poses", "width", "n_between", "n_contact", "cost_between_fingers", "cost_contact_patch",
            "collides", "below_table")}
        for r in range(cfg.num_rolls):
            theta = phases + 2 * np.pi * r / cfg.num_rolls
            cs, sn = np.cos(theta), np.sin(theta)
            x_all = cs[sop] * db - sn[sop] * da  # d . x, x = y x z = cos v - sin u
            # every test below needs |x| within the palm's half width: work on that slab only
            sub = np.flatnonzero(np.abs(x_all) <= phx + m)
            seg = _Segments(sop[sub], s_count)
            x_local = x_all[sub]
            z_local = cs[sop[sub]] * da[sub] + sn[sop[sub]] * db[sub]  # d . z, z = cos u + sin v
            c_sub, w_sub = dc[sub], ny2[sub]
            in_xz = (np.abs(x_local) <= hx) & (z_local >= g.palm_z_max) & (z_local <= g.finger_z_max)
            first = in_xz & (np.abs(c_sub) <= half)
            n_first = seg.count(first)
            shift = np.where(n_first > 0, (seg.max(c_sub, first) + seg.min(c_sub, first)) / 2.0, 0.0)
            y_local = c_sub - shift[seg.ids]

            between = in_xz & (np.abs(y_local) <= half)
            n_between = seg.count(between)
            width = np.where(n_between > 0, seg.max(y_local, between) - seg.min(y_local, between), 0.0)

            ay = np.abs(y_local)
            finger_hit = ((np.abs(x_local) <= hx + m) & (z_local >= g.finger_z_min - m)
                          & (z_local <= g.finger_z_max + m) & (ay >= half - m)
                          & (ay <= half + g.finger_thickness + m))
            palm_hit = (ay <= phy + m) & (z_local >= g.palm_z_min - m) & (z_local <= g.palm_z_max + m)

            pad = (np.abs(x_local) <= pad_hx) & (z_local >= g.pad_z_min) & (z_local <= g.pad_z_max) & (ay <= half)
            pmax, pmin = seg.max(y_local, pad), seg.min(y_local, pad)
            contact = pad & ((y_local >= pmax[seg.ids] - cfg.contact_depth)
                             | (y_local <= pmin[seg.ids] + cfg.contact_depth))

            R = np.stack([cs[:, None] * v - sn[:, None] * u, y_axis, cs[:, None] * u + sn[:, None] * v], axis=2)
            T = np.tile(np.eye(4), (s_count, 1, 1))
            T[:, :3, :3] = R  # columns: the TCP axes in the world
            T[:, :3, 3] = c0 + shift[:, None] * y_axis
            cols["poses"].append(T)
            cols["width"].append(width)
            cols["n_between"].append(n_between)
            cols["n_contact"].append(seg.count(contact))
            cols["cost_between_fingers"].append(-seg.sum(np.where(between, w_sub, 0.0)))
            cols["cost_contact_patch"].append(-seg.sum(np.where(contact, w_sub, 0.0)))
            cols["collides"].append(seg.count(finger_hit | palm_hit) > 0)
            if table_z is None:
                cols["below_table"].append(np.zeros(s_count, dtype=bool))
            else:
                cols["below_table"].append(_lowest_z(R, T[:, :3, 3], boxes) < table_z + cfg.table_clearance)

        out = {k: np.concatenate(v) for k, v in cols.items()}
        too_wide = out["width"] > cfg.max_width
        too_few = out["n_between"] < cfg.min_points_between
        if cfg.cost == "contact_patch":
            too_few |= out["n_contact"] < cfg.min_contact_points
        valid = ~out["collides"] & ~out["below_table"] & ~too_wide & ~too_few
        return CandidateBatch(out["poses"], out["width"], out["n_between"], out["n_contact"],
                              out["cost_between_fingers"], out["cost_contact_patch"], out["collides"],
                              out["below_table"], too_wide, too_few, valid, np.tile(seeds, cfg.num_rolls))


def sample_antipodal_grasps(points: np.ndarray, normals: np.ndarray, target_mask: np.ndarray | None = None,
                            table_z: float | None = None, config: AntipodalConfig | None = None,
                            gripper: GripperGeometry = PANDA_GRIPPER) -> list[GraspCandidate]:
    """Functional form of :meth:`AntipodalSampler.sample`."""
    return AntipodalSampler(config, gripper).sample(points, normals, target_mask, table_z)
