"""Fit to the observation: each matched object's table placement and size against its depth.

The matcher (:mod:`recon.matching`) keeps the detection's pose and box; a pose network's
errors therefore pass straight into the twin: a mug whose handle points the wrong way, a
box that is too small (FFB6D-8OBB's mug boxes were often far too narrow) or a few
centimetres off. :func:`fit_placement` refines, per object and for each of the best
``models`` candidates of its match,

* its placement on the table: ``x``, ``y`` (world, metres) and the yaw about world up
  (the object is first turned upright, by the smallest rotation taking its canonical y
  to world +z, as :mod:`recon.refine` does; its base rests on the fitted plane, the final
  height set by :func:`recon.support.rest_on_plane`), and
* its 3-DoF scale (a factor per canonical axis, searched as log-scales within
  ``[min_scale, max_scale]`` of the matched box),

by ``scipy.optimize.least_squares`` (soft-L1 loss, scale ``loss_scale_m``) on two kinds
of residual, all in metres:

**Visible surface** (one per observed point, a seeded subset of ``observed_points``): the
distance of the observed point to the nearest model surface sample (``model_points`` of
them, a k-d tree), measured to that sample's tangent plane while the point lies within
the sample spacing of it (the point-to-point distance has a floor of half the spacing),
truncated at ``truncation_m``.

**Free space** (one per model sample and view, weight ``free_space_weight``): a sample
whose normal faces the camera and that would be seen *in front of* the measured depth at
its pixel by more than ``free_space_tolerance_m`` occupies space the sensor saw through.
Such a sample counts where no observed point of the object explains its pixel: off the
object's silhouette (the pixels of its observed points in that view, dilated by one pixel,
plus ``free_space_margin_px``) the residual is the sample's distance to the silhouette in
the image, in metres at the sample's depth (a distance transform, interpolated), which
moves the surface sideways back onto the object's pixels instead of merely pushing it away
from the camera. On the silhouette the visible-surface term decides (a pixel there whose
depth lies far behind is the sensor's artefact at an edge: SimKinect shifts and loses edge
pixels, and counting them shrank correct boxes by 10-25 %). Samples on pixels
without depth, outside the image or behind the measured surface (occluded) cost nothing.
The measured depth is the minimum over 3x3 pixels, so that silhouette edges and sensor
noise do not read as free space. For a fused multi-view detection every view's depth
contributes (the silhouette in each view from the fused points that agree with that
view's depth); a view that sees none of them is skipped.

Mugs, whose handle the network often gets wrong, start from the matched yaw and from it
+-90 and 180 degrees; the other categories are symmetric about their up axis and keep
their yaw. Every start and model is fitted briefly, the best is fitted to convergence,
and the lowest-cost one is kept. It replaces the matched placement only when its cost is
lower by both ``min_improvement_mm`` and ``min_improvement_frac`` (costs as an RMS-like
residual in millimetres): a fit that barely changes the cost is within the noise of the
depth, and an exact detection is left exactly as it was.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import distance_transform_edt, minimum_filter
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from data.scene_spec import PlacedObject

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from data.objects.model import ObjectModel
    from recon.matching import Match
    from recon.support import TablePlane

log = logging.getLogger(__name__)

UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class FitConfig:
    """Settings of the fit to the observation (metres, degrees, world frame unless noted).

    ``enabled``: False keeps the matched placements (the thesis's pipeline).
    ``models``: how many of the match's best candidates (``Match.candidates``) are fitted.
    ``model_points``: surface samples per model (a prefix of its cached, randomly ordered
    samples); ``observed_points``: observed points used (a seeded random subset).
    ``mug_yaw_starts_deg``: yaw offsets (degrees, about world up, from the matched yaw) a
    mug's fit starts from; other categories start from the matched yaw only and keep it.
    ``max_shift_m``: bound on the change of x and y (world, metres); ``max_yaw_deg``: on the
    yaw change from each start (degrees); ``min_scale``/``max_scale``: bounds on each
    canonical axis' factor relative to the matched box (dimensionless).
    ``truncation_m``: visible-surface residuals are clipped at this (metres);
    ``loss_scale_m``: the soft-L1 loss is quadratic below this residual (metres).
    ``free_space_tolerance_m``: a camera-facing model sample counts as seen in front of
    the measured depth only beyond this (metres, along the camera's optical axis);
    ``free_space_weight``: weight of the free-space residuals against the visible-surface
    ones (dimensionless); ``free_space_truncation_m``: they are clipped at this (metres).
    ``scale_prior_m``: a weak pull of the log-scales towards the matched box, as a residual
    of ``scale_prior_m`` per unit log-scale per observed point (metres; 0: none).
    ``free_space_margin_px``: off the object's silhouette, samples within this many pixels
    of it are not counted (the depth sensor loses or shifts the pixels at object edges).
    ``coarse_evaluations``: solver iterations (``max_nfev``; each also evaluates a
    numerical Jacobian) of each (model, start) pair's brief fit; ``final_fits``: how many
    of the best pairs are then fitted further, for up to ``max_evaluations`` iterations.
    ``min_improvement_mm``/``min_improvement_frac``: the fitted placement is kept only when
    its cost (an RMS-like residual, millimetres) is lower than the matched one's by both
    this much and this fraction.
    ``seed``: of the observed-point subset.
    """

    enabled: bool = False
    models: int = 3
    model_points: int = 1000
    observed_points: int = 300
    mug_yaw_starts_deg: tuple[float, ...] = (0.0, 90.0, -90.0, 180.0)
    max_shift_m: float = 0.03
    max_yaw_deg: float = 50.0
    min_scale: float = 0.5
    max_scale: float = 2.5
    truncation_m: float = 0.02
    loss_scale_m: float = 0.004
    free_space_tolerance_m: float = 0.01
    free_space_weight: float = 1.0
    free_space_truncation_m: float = 0.03
    free_space_margin_px: float = 2.0
    scale_prior_m: float = 0.003
    coarse_evaluations: int = 6
    max_evaluations: int = 25
    final_fits: int = 2
    min_improvement_mm: float = 0.3
    min_improvement_frac: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "mug_yaw_starts_deg", tuple(float(v) for v in self.mug_yaw_starts_deg))
        ints = {"models": 1, "model_points": 16, "observed_points": 16, "coarse_evaluations": 1,
                "max_evaluations": 1, "final_fits": 1}
        for name, low in ints.items():
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= low):
                raise ValueError(f"FitConfig.{name} must be an integer >= {low}, got {v!r}")
        positive = ("max_yaw_deg", "truncation_m", "loss_scale_m", "free_space_truncation_m")
        non_negative = ("max_shift_m", "free_space_tolerance_m", "free_space_weight", "free_space_margin_px",
                        "scale_prior_m",
                        "min_improvement_mm", "min_improvement_frac")
        for name in (*positive, *non_negative):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and (v > 0 if name in positive else v >= 0)):
                raise ValueError(f"FitConfig.{name} must be finite and {'> 0' if name in positive else '>= 0'}, "
                                 f"got {v!r}")
        if not (isinstance(self.min_scale, (int, float)) and 0 < self.min_scale <= 1):
            raise ValueError(f"FitConfig.min_scale must be in (0, 1], got {self.min_scale!r}")
        if not (isinstance(self.max_scale, (int, float)) and math.isfinite(self.max_scale) and self.max_scale >= 1):
            raise ValueError(f"FitConfig.max_scale must be finite and >= 1, got {self.max_scale!r}")
        if not self.min_improvement_frac < 1:
            raise ValueError(f"FitConfig.min_improvement_frac must be < 1, got {self.min_improvement_frac!r}")
        if not self.mug_yaw_starts_deg or not all(math.isfinite(v) for v in self.mug_yaw_starts_deg):
            raise ValueError(f"FitConfig.mug_yaw_starts_deg must be a non-empty list of finite angles, "
                             f"got {self.mug_yaw_starts_deg!r}")


@dataclass
class DepthView:
    """One depth image for the free-space term: ``depth_min`` (H, W) metres, the 3x3 minimum
    of the valid depth (inf where none), ``K`` (3, 3) intrinsics, ``T_cam_from_world`` (4, 4)."""

    depth_min: np.ndarray
    K: np.ndarray
    T_cam_from_world: np.ndarray

    @classmethod
    def build(cls, depth: np.ndarray, K: np.ndarray, T_world_from_cam: np.ndarray) -> DepthView:
        d = np.asarray(depth, dtype=np.float64)
        d = np.where(np.isfinite(d) & (d > 0), d, np.inf)
        return cls(minimum_filter(d, size=3, mode="constant", cval=np.inf), np.asarray(K, dtype=np.float64),
                   np.linalg.inv(np.asarray(T_world_from_cam, dtype=np.float64)))

    @property
    def centre(self) -> np.ndarray:
        """The camera centre, world frame."""
        T = np.linalg.inv(self.T_cam_from_world)
        return T[:3, 3]

    def project(self, world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, v, z) pixel coordinates and camera depth of world points (n, 3)."""
        T = self.T_cam_from_world
        pc = world @ T[:3, :3].T + T[:3, 3]
        z = pc[:, 2]
        zs = np.where(z > 1e-6, z, 1e-6)
        return self.K[0, 0] * pc[:, 0] / zs + self.K[0, 2], self.K[1, 1] * pc[:, 1] / zs + self.K[1, 2], z


@dataclass
class _Silhouette:
    """The object's pixels in one view: a cropped distance transform (pixels to the nearest
    object pixel) with its top-left corner (u0, v0)."""

    view: DepthView
    dt: np.ndarray
    u0: int
    v0: int
    centre: np.ndarray

    @classmethod
    def build(cls, view: DepthView, points_world: np.ndarray, tolerance: float, margin: float) -> _Silhouette | None:
        h, w = view.depth_min.shape
        u, v, z = view.project(points_world)
        ui, vi = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)
        ok = (z > 0) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        ui, vi, z = ui[ok], vi[ok], z[ok]
        # only the points this view actually sees (fused points of other views may be hidden here)
        seen = z <= view.depth_min[vi, ui] + 2.0 * tolerance + 0.01
        ui, vi = ui[seen], vi[seen]
        if len(ui) < 10:
            return None
        size = max(int(ui.max() - ui.min()), int(vi.max() - vi.min()), 4)
        pad = int(margin * size) + 8
        u0, v0 = max(int(ui.min()) - pad, 0), max(int(vi.min()) - pad, 0)
        u1, v1 = min(int(ui.max()) + pad + 1, w), min(int(vi.max()) + pad + 1, h)
        mask = np.zeros((v1 - v0, u1 - u0), dtype=bool)
        mask[vi - v0, ui - u0] = True
        from scipy.ndimage import binary_dilation

        mask = binary_dilation(mask, iterations=1)
        return cls(view, distance_transform_edt(~mask).astype(np.float64), u0, v0, view.centre)

    def distance(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Pixels from (u, v) to the silhouette (bilinear in the crop, plus the way to it)."""
        h, w = self.dt.shape
        x, y = u - self.u0, v - self.v0
        xc, yc = np.clip(x, 0.0, w - 1.0), np.clip(y, 0.0, h - 1.0)
        x0, y0 = np.minimum(np.floor(xc).astype(np.int64), w - 2), np.minimum(np.floor(yc).astype(np.int64), h - 2)
        fx, fy = xc - x0, yc - y0
        d = self.dt
        val = ((1 - fx) * (1 - fy) * d[y0, x0] + fx * (1 - fy) * d[y0, x0 + 1] + (1 - fx) * fy * d[y0 + 1, x0]
               + fx * fy * d[y0 + 1, x0 + 1])
        return val + np.hypot(x - xc, y - yc)


@dataclass
class FitResult:
    """The outcome for one object: ``placed``/``model`` (the input ones when the fit was not
    kept) and the provenance ``record``."""

    placed: PlacedObject
    model: ObjectModel
    accepted: bool
    record: dict = field(default_factory=dict)


def _yaw_rotation(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _upright(R: np.ndarray) -> np.ndarray:
    from recon.refine import upright_rotation

    return upright_rotation(R)[0]


class _Problem:
    """Residuals of one model against one object's observation."""

    def __init__(self, model: ObjectModel, observed: np.ndarray, silhouettes: list[_Silhouette],
                 plane: TablePlane, cfg: FitConfig, clearance: float):
        p, n = model.surface_points()
        if len(p) < cfg.model_points:
            p, n = model.surface_points(cfg.model_points)
        self.model, self.P, self.N = model, p[: cfg.model_points], n[: cfg.model_points]
        self.extents = np.asarray(model.extents, dtype=np.float64)
        self.obs, self.sil, self.plane, self.cfg, self.clearance = observed, silhouettes, plane, cfg, clearance
        # Spacing of the unit-scale samples: within it, a point is measured to the tangent plane.
        d, _ = cKDTree(self.P).query(self.P, k=2)
        self.spacing = float(np.median(d[:, 1]))
        self.n_residuals = len(observed) + len(self.P) * len(silhouettes)

    def residuals(self, R: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Visible-surface then free-space residuals (metres) of the model at rotation ``R``
        (world from canonical), centre ``c`` and per-axis mesh scale ``s``."""
        cfg = self.cfg
        ps = self.P * s
        ns = self.N / s
        ns /= np.linalg.norm(ns, axis=1, keepdims=True)
        oc = (self.obs - c) @ R
        dist, j = cKDTree(ps).query(oc, workers=1)
        ptp = np.einsum("ij,ij->i", oc - ps[j], ns[j])
        tangential = np.sqrt(np.maximum(dist * dist - ptp * ptp, 0.0))
        excess = np.maximum(tangential - 0.5 * self.spacing * float(np.mean(s)), 0.0)
        r_obs = np.where(excess > 0, np.sign(ptp) * np.sqrt(ptp * ptp + excess * excess), ptp)
        out = [np.clip(r_obs, -cfg.truncation_m, cfg.truncation_m)]
        if self.sil:
            world = ps @ R.T + c
            nw = ns @ R.T
            for sil in self.sil:
                view = sil.view
                u, v, z = view.project(world)
                h, w = view.depth_min.shape
                ui, vi = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)
                inside = (z > 0) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
                zm = np.full(len(z), np.inf)
                zm[inside] = view.depth_min[vi[inside], ui[inside]]
                facing = np.einsum("ij,ij->i", sil.centre - world, nw) > 0
                gap = zm - cfg.free_space_tolerance_m - z
                viol = facing & np.isfinite(zm) & (gap > 0)
                r = np.zeros(len(z))
                if viol.any():
                    off = sil.distance(u[viol], v[viol])
                    # On the silhouette the observed points speak (a pixel there whose depth lies far
                    # behind is the sensor's artefact at an edge, not free space); off it, the way back.
                    r[viol] = np.maximum(off - cfg.free_space_margin_px, 0.0) * z[viol] / view.K[0, 0]
                out.append(cfg.free_space_weight * np.minimum(r, cfg.free_space_truncation_m))
        return np.concatenate(out)

    def cost_mm(self, r: np.ndarray) -> float:
        """The soft-L1 cost of residuals ``r`` as an RMS-like residual per observed point, mm."""
        f = self.cfg.loss_scale_m
        rho = 2.0 * (np.sqrt(1.0 + (r / f) ** 2) - 1.0) * f * f
        return 1000.0 * math.sqrt(float(rho.sum()) / max(len(self.obs), 1))


def _observed_world(match: Match, T_world: np.ndarray, n: int, seed: int) -> np.ndarray:
    det = match.detection
    pts = np.asarray(det.points, dtype=np.float64).reshape(-1, 3)
    pts = pts @ T_world[:3, :3].T + T_world[:3, 3]
    return pts[np.isfinite(pts).all(axis=1)]


def fit_placement(match: Match, placed: PlacedObject, plane: TablePlane, views: list[DepthView],
                  db: ObjectDatabase, T_world_from_cam: np.ndarray, cfg: FitConfig = FitConfig(),
                  clearance: float = 0.0005) -> FitResult:
    """Fit one matched object (``placed``: its placement after matching and
    :func:`~recon.support.rest_on_plane`) to its observed points and to ``views``' depth.

    ``T_world_from_cam`` (4, 4) places the detection's points (camera frame for one view,
    the identity for fused detections) in the world; ``views`` the depth images of the
    free-space term (may be empty: then only the visible surface counts).
    """
    from recon.support import rest_on_plane

    t0 = time.perf_counter()
    model0 = match.model
    if not cfg.enabled:
        return FitResult(placed, model0, False, {"enabled": False})
    T_world = np.asarray(T_world_from_cam, dtype=np.float64)
    allpts = _observed_world(match, T_world, cfg.observed_points, cfg.seed)
    if len(allpts) < 10:
        return FitResult(placed, model0, False, {"skipped": f"{len(allpts)} observed points"})
    rng = np.random.default_rng([cfg.seed, int(placed.instance_id), len(allpts)])
    obs = allpts if len(allpts) <= cfg.observed_points else allpts[rng.choice(len(allpts), cfg.observed_points,
                                                                               replace=False)]
    margin = cfg.max_scale - 1.0 + 0.25
    sil = [s for v in views if (s := _Silhouette.build(v, allpts, cfg.free_space_tolerance_m, margin)) is not None]

    ids = [model0.model_id] + [m for m, _ in match.candidates if m != model0.model_id]
    models = [model0] + [db.get(placed.category, m) for m in ids[1: cfg.models]]
    box = model0.extents * placed.mesh_scale  # the matched metric box, canonical axes
    problems = [_Problem(m, obs, sil, plane, cfg, clearance) for m in models]

    before = problems[0]
    cost0 = before.cost_mm(before.residuals(placed.pose[:3, :3], np.asarray(placed.position), placed.mesh_scale))

    R0 = _upright(placed.pose[:3, :3])
    x0, y0 = placed.position[0], placed.position[1]
    mug = placed.category == "mug"
    starts = cfg.mug_yaw_starts_deg if mug else (0.0,)
    n_obs = len(obs)
    prior = cfg.scale_prior_m * math.sqrt(n_obs)
    lo_l, hi_l = math.log(cfg.min_scale), math.log(cfg.max_scale)
    shift = max(cfg.max_shift_m, 1e-9)
    yaw_b = math.radians(cfg.max_yaw_deg) if mug else 0.0

    def unpack(prob: _Problem, q: np.ndarray, yaw0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if mug:
            dx, dy, dyaw, *ls = q
        else:
            (dx, dy, *ls), dyaw = q, 0.0
        s0 = box / prob.extents
        s = s0 * np.exp(np.asarray(ls))
        R = _yaw_rotation(yaw0 + dyaw) @ R0
        x, y = x0 + dx, y0 + dy
        z = plane.height_at(x, y) + (0.5 * prob.extents[1] * s[1] + clearance) / float(plane.normal[2])
        return R, np.array([x, y, z]), s

    def fun(q: np.ndarray, prob: _Problem, yaw0: float) -> np.ndarray:
        r = prob.residuals(*unpack(prob, q, yaw0))
        if prior > 0:
            r = np.concatenate([r, prior * np.asarray(q[-3:])])
        return r

    k = 6 if mug else 5
    lb = np.array(([-shift, -shift, -yaw_b] if mug else [-shift, -shift]) + [lo_l] * 3)
    ub = np.array(([shift, shift, yaw_b] if mug else [shift, shift]) + [hi_l] * 3)
    if yaw_b == 0.0 and mug:
        lb[2], ub[2] = -1e-9, 1e-9
    if cfg.max_shift_m == 0:
        lb[:2], ub[:2] = -1e-9, 1e-9

    def solve(prob: _Problem, yaw0: float, q0: np.ndarray, nfev: int):
        return least_squares(fun, q0, bounds=(lb, ub), loss="soft_l1", f_scale=cfg.loss_scale_m, max_nfev=nfev,
                             args=(prob, yaw0), x_scale=np.array(([0.01, 0.01, 0.2] if mug else [0.01, 0.01])
                                                                 + [0.1] * 3), method="trf")

    trials = []
    for mi, prob in enumerate(problems):
        for yd in starts:
            yaw0 = math.radians(yd)
            res = solve(prob, yaw0, np.zeros(k), cfg.coarse_evaluations)
            trials.append((prob.cost_mm(prob.residuals(*unpack(prob, res.x, yaw0))), mi, yaw0, res.x))
    trials.sort(key=lambda t: t[0])
    # The best few (model, start) pairs of the brief fits are fitted to convergence.
    finals = []
    for _, mi, yaw0, q in trials[: cfg.final_fits]:
        prob = problems[mi]
        res = solve(prob, yaw0, q, cfg.max_evaluations)
        finals.append((prob.cost_mm(prob.residuals(*unpack(prob, res.x, yaw0))), mi, yaw0, res.x))
    cost1, mi, yaw0, q = min(finals, key=lambda t: t[0])
    prob = problems[mi]
    R, c, s = unpack(prob, q, yaw0)
    accepted = cost1 < cost0 - cfg.min_improvement_mm and cost1 < cost0 * (1.0 - cfg.min_improvement_frac)
    rec = {"cost_before_mm": cost0, "cost_after_mm": cost1, "accepted": bool(accepted),
           "model_id": prob.model.model_id, "matched_model_id": model0.model_id,
           "model_rechosen": bool(accepted and prob.model.model_id != model0.model_id),
           "shift_m": [float(q[0]), float(q[1])],
           "yaw_change_deg": float(math.degrees(yaw0 + (q[2] if mug else 0.0))),
           "scale_change": (s / (box / prob.extents)).tolist(), "views": len(sil),
           "observed_points": n_obs}
    out_placed, out_model = placed, model0
    if accepted:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, c
        g = float(np.prod(s) ** (1.0 / 3.0))
        out_placed = PlacedObject.from_pose(placed.category, prob.model.model_id, T, scale=g,
                                            extents_scale=tuple(s / g), instance_id=placed.instance_id)
        out_placed = rest_on_plane(out_placed, prob.model, plane, clearance)
        out_model = prob.model
    rec["seconds"] = time.perf_counter() - t0
    return FitResult(out_placed, out_model, bool(accepted), rec)


def fit_scene(matches: list[Match], placed: list[PlacedObject], plane: TablePlane, views: list[DepthView],
              db: ObjectDatabase, T_world_from_cam: np.ndarray, cfg: FitConfig = FitConfig(),
              clearance: float = 0.0005) -> list[FitResult]:
    """:func:`fit_placement` for every matched object, in order."""
    out = []
    for m, p in zip(matches, placed, strict=True):
        r = fit_placement(m, p, plane, views, db, T_world_from_cam, cfg, clearance)
        log.info("fit %s %d: cost %.2f -> %.2f mm (%s), %.2f s", p.category, p.instance_id,
                 r.record.get("cost_before_mm", float("nan")), r.record.get("cost_after_mm", float("nan")),
                 "kept" if r.accepted else "not kept", r.record.get("seconds", 0.0))
        out.append(r)
    return out


__all__ = ["FitConfig", "FitResult", "DepthView", "fit_placement", "fit_scene"]
