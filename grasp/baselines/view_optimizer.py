"""Trajectory optimisation of the gripper camera's next views (thesis 2.4.1, Eq. 2.2-2.3 after
[KSP+15]).

State: the 7 arm joints ``x_t`` (rad); control: joint velocities ``u_t`` (rad/s), held for
``step_s`` seconds, ``x_{t+1} = x_t + u_t * step_s`` over a horizon of ``T`` steps. Each
occluded region ``m`` (:class:`~grasp.baselines.frontiers.OccludedRegion`) is a Gaussian
whose covariance an extended Kalman filter shrinks with every view: the view measures the
region's mean directly (``H = I``) with variance ``r(sd)``, small where the mean is
visible and large where it is not, switched by a sigmoid of the *visibility signed
distance* ``sd`` (m, negative when visible): the larger of the mean's signed distance to
the camera's view frustum and, for every occluder box, how deep the line of sight from
the camera to the mean runs through that box. The mean does not move (a static scene).

The cost, minimised by SQP (scipy's SLSQP) over ``u_0 .. u_{T-1}`` within the joint
speed bounds, with every ``x_t`` inside the joint limits less a margin:

    sum_t [ effort_weight * |u_t|^2 + uncertainty_weight * sum_m tr(Sigma_{t+1}^m) / tr(Sigma_0^m) ]
        + terminal_weight * sum_m tr(Sigma_T^m) / tr(Sigma_0^m)

Each region's trace is divided by its prior's (Eq. 2.2 with a weight per region,
``beta / tr(Sigma_0^m)``): a region a few centimetres across has a trace of 1e-3 m^2, and
with one weight for all the effort term would always win, so the optimiser would not move.

Its uncertainty term is flat wherever no view sees a region, so the search starts from
the thesis's heuristic: a straight joint-space line (:func:`initial_controls`) towards a
pose that looks at the mean of the regions from beyond their occluders
(:func:`look_from_beyond`; the baseline takes the reachable one of several azimuths whose
single view would leave the least uncertainty, :meth:`ViewTrajectoryProblem.view_uncertainty`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from grasp.baselines.frontiers import OccludedRegion, OccluderBox


@dataclass(frozen=True)
class ViewOptimizerConfig:
    """Settings of the view trajectory optimisation (rad, s, m).

    * ``horizon`` steps of ``step_s`` seconds; joint speeds within ``max_joint_speed``;
      states ``joint_margin`` inside the joint limits.
    * Cost weights ``effort_weight`` (per (rad/s)^2), ``uncertainty_weight`` and
      ``terminal_weight`` (per m^2 of covariance trace).
    * Measurement noise: standard deviation ``sigma_visible_m`` where the region's mean is
      in view, ``sigma_hidden_m`` where it is not, switched over ``visibility_softness_m``.
    * ``max_iterations`` of SLSQP; ``segment_samples`` points on each line of sight (48 on
      0.6 m: one every 13 mm, under the thinnest object's width).
    """

    horizon: int = 5
    step_s: float = 0.5
    max_joint_speed: float = 0.6
    joint_margin: float = 0.1
    effort_weight: float = 0.01
    uncertainty_weight: float = 1.0
    terminal_weight: float = 2.0
    sigma_visible_m: float = 0.002
    sigma_hidden_m: float = 1.0
    visibility_softness_m: float = 0.005
    max_iterations: int = 30
    segment_samples: int = 48

    def __post_init__(self) -> None:
        for name in ("horizon", "max_iterations", "segment_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"ViewOptimizerConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("step_s", "max_joint_speed", "sigma_visible_m", "sigma_hidden_m", "visibility_softness_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ViewOptimizerConfig.{name} must be positive, got {getattr(self, name)!r}")
        for name in ("joint_margin", "effort_weight", "uncertainty_weight", "terminal_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"ViewOptimizerConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if not self.sigma_visible_m < self.sigma_hidden_m:
            raise ValueError("ViewOptimizerConfig: sigma_visible_m must be below sigma_hidden_m")


@dataclass(frozen=True)
class Pinhole:
    """The moving camera: intrinsics ``K`` (3, 3), image ``width`` x ``height`` pixels, depth range (m)."""

    K: np.ndarray
    width: int
    height: int
    near: float
    far: float

    def frustum_planes(self) -> np.ndarray:
        """(4, 3) unit normals of the side planes through the camera centre, pointing out
        of the frustum (OpenCV camera frame)."""
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        x0, x1 = (0.0 - cx) / fx, (self.width - cx) / fx
        y0, y1 = (0.0 - cy) / fy, (self.height - cy) / fy
        n = np.array([[-1.0, 0.0, x0], [1.0, 0.0, -x1], [0.0, -1.0, y0], [0.0, 1.0, -y1]])
        return n / np.linalg.norm(n, axis=1, keepdims=True)


def visibility_signed_distance(points: np.ndarray, T_world_cv: np.ndarray, camera: Pinhole,
                               boxes: Sequence[OccluderBox], samples: int = 48, end_margin: float = 0.02) -> np.ndarray:
    """Visibility signed distances (M,) m of world ``points`` (M, 3) from a camera at
    ``T_world_cv``: negative when a point is inside the frustum and no box blocks its line
    of sight (the last ``end_margin`` m of it, where a point touches its own occluder, not
    counted), positive by how far it is outside the frustum or how deep the line runs
    through a box."""
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    R, eye = T_world_cv[:3, :3], T_world_cv[:3, 3]
    p = (points - eye) @ R
    sd = np.maximum.reduce([(p @ camera.frustum_planes().T).max(axis=1), camera.near - p[:, 2],
                            p[:, 2] - camera.far])
    if boxes:
        length = np.linalg.norm(points - eye, axis=1)
        end = np.maximum(0.0, 1.0 - end_margin / np.maximum(length, 1e-9))
        s = np.linspace(0.0, 1.0, samples)[None, :, None] * end[:, None, None]
        lines = eye + s * (points - eye)[:, None, :]                              # (M, S, 3)
        centres = np.stack([b.centre for b in boxes])                             # (K, 3)
        axes = np.stack([b.axes for b in boxes])                                  # (K, 3, 3)
        half = np.stack([b.half for b in boxes])                                  # (K, 3)
        local = np.einsum("kmsj,kji->kmsi", lines[None] - centres[:, None, None], axes)
        q = np.abs(local) - half[:, None, None]
        sdf = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)   # (K, M, S)
        sd = np.maximum(sd, (-sdf.min(axis=2)).max(axis=0))
    return sd


def measurement_variance(sd: float, cfg: ViewOptimizerConfig) -> float:
    """Variance (m^2) of a view's measurement of a region whose visibility signed distance
    is ``sd`` (m): from ``sigma_visible_m^2`` to ``sigma_hidden_m^2``, interpolated in log
    space by a sigmoid of ``sd / visibility_softness_m`` (interpolating the variances
    themselves would let the hidden one leak centimetres of noise into clear views)."""
    lo, hi = math.log(cfg.sigma_visible_m ** 2), math.log(cfg.sigma_hidden_m ** 2)
    z = float(np.clip(sd / cfg.visibility_softness_m, -50.0, 50.0))
    return math.exp(lo + (hi - lo) / (1.0 + math.exp(-z)))


def ekf_update(cov: np.ndarray, variance: float) -> np.ndarray:
    """Covariance after a direct measurement (``H = I``) of variance ``variance`` (m^2)."""
    S = cov + variance * np.eye(3)
    return cov - cov @ np.linalg.solve(S, cov)


class ViewTrajectoryProblem:
    """The optimisation of one horizon from arm joints ``q0`` (7,).

    ``camera_pose`` maps arm joints (7,) to the gripper camera's ``T_world_cv``;
    ``limits`` (7, 2) are the arm's joint limits (rad).
    """

    def __init__(self, q0: np.ndarray, regions: Sequence[OccludedRegion], boxes: Sequence[OccluderBox],
                 camera: Pinhole, camera_pose: Callable[[np.ndarray], np.ndarray], limits: np.ndarray,
                 cfg: ViewOptimizerConfig):
        self.q0 = np.asarray(q0, dtype=np.float64).reshape(7)
        self.regions, self.boxes = list(regions), list(boxes)
        self.camera, self.camera_pose, self.cfg = camera, camera_pose, cfg
        self.lo = np.asarray(limits, dtype=np.float64)[:, 0] + cfg.joint_margin
        self.hi = np.asarray(limits, dtype=np.float64)[:, 1] - cfg.joint_margin
        self.evaluations = 0

    def states(self, u: np.ndarray) -> np.ndarray:
        """Joint states (T, 7) after each step of the controls ``u`` (T * 7,)."""
        return self.q0 + self.cfg.step_s * np.cumsum(u.reshape(self.cfg.horizon, 7), axis=0)

    def covariances(self, states: np.ndarray) -> list[list[np.ndarray]]:
        """Per step, the regions' covariances after that step's view."""
        covs = [r.cov for r in self.regions]
        means = np.stack([r.mean for r in self.regions])
        out = []
        for x in states:
            sd = visibility_signed_distance(means, self.camera_pose(x), self.camera, self.boxes,
                                            self.cfg.segment_samples)
            covs = [ekf_update(c, measurement_variance(float(d), self.cfg)) for c, d in zip(covs, sd, strict=True)]
            out.append(covs)
        return out

    def cost(self, u: np.ndarray) -> float:
        self.evaluations += 1
        cfg = self.cfg
        prior = [float(np.trace(r.cov)) for r in self.regions]
        traces = [sum(float(np.trace(c)) / p for c, p in zip(step, prior, strict=True))
                  for step in self.covariances(self.states(u))]
        effort = float((u ** 2).sum())
        return cfg.effort_weight * effort + cfg.uncertainty_weight * sum(traces) + cfg.terminal_weight * traces[-1]

    def uncertainty(self, u: np.ndarray) -> float:
        """Summed covariance trace (m^2) after the whole horizon of ``u``."""
        return sum(float(np.trace(c)) for c in self.covariances(self.states(u))[-1])

    def view_uncertainty(self, x: np.ndarray) -> float:
        """Summed normalised covariance trace after one view from arm joints ``x`` (7,)."""
        sd = visibility_signed_distance(np.stack([r.mean for r in self.regions]), self.camera_pose(x), self.camera,
                                        self.boxes, self.cfg.segment_samples)
        return sum(float(np.trace(ekf_update(r.cov, measurement_variance(float(d), self.cfg))) / np.trace(r.cov))
                   for r, d in zip(self.regions, sd, strict=True))

    def prior_uncertainty(self) -> float:
        return sum(float(np.trace(r.cov)) for r in self.regions)

    def solve(self, u_init: np.ndarray) -> np.ndarray:
        """SLSQP from ``u_init`` (T * 7,); the controls (T * 7,) it ends with, kept inside the bounds."""
        from scipy.optimize import minimize

        cfg = self.cfg
        n = cfg.horizon * 7
        # x_t = q0 + dt * A u (A: block lower triangular of identities): linear limits
        A = np.kron(np.tril(np.ones((cfg.horizon, cfg.horizon))), np.eye(7)) * cfg.step_s
        lo, hi = np.tile(self.lo - self.q0, cfg.horizon), np.tile(self.hi - self.q0, cfg.horizon)
        constraints = [{"type": "ineq", "fun": lambda u: A @ u - lo, "jac": lambda u: A},
                       {"type": "ineq", "fun": lambda u: hi - A @ u, "jac": lambda u: -A}]
        bounds = [(-cfg.max_joint_speed, cfg.max_joint_speed)] * n
        u0 = np.clip(np.asarray(u_init, dtype=np.float64).reshape(n), -cfg.max_joint_speed, cfg.max_joint_speed)
        res = minimize(self.cost, u0, method="SLSQP", bounds=bounds, constraints=constraints,
                       options={"maxiter": cfg.max_iterations, "ftol": 1e-6, "eps": 1e-3})
        u = np.clip(res.x, -cfg.max_joint_speed, cfg.max_joint_speed)
        return u if self.cost(u) <= self.cost(u0) else u0


HEURISTIC_AZIMUTHS_DEG: tuple[float, ...] = (0.0, 45.0, -45.0, 90.0, -90.0, 135.0, -135.0, 180.0)
"""Azimuths of the heuristic views, from the side away from the occluders (0) round to the
occluders' side (180): the far side of the table is often out of the arm's reach."""


def look_from_beyond(regions: Sequence[OccludedRegion], boxes: Sequence[OccluderBox], distance: float,
                     elevation_deg: float, azimuth_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(eye, centre) of a heuristic view: the voxel-weighted mean of the regions seen from
    ``distance`` m at ``elevation_deg``, from the side of the regions away from their
    occluders, turned by ``azimuth_deg`` about the vertical."""
    w = np.array([r.n_voxels for r in regions], dtype=np.float64)
    centre = (np.stack([r.mean for r in regions]) * w[:, None]).sum(axis=0) / w.sum()
    away = np.zeros(2)
    for r, wi in zip(regions, w, strict=True):
        d = r.mean[:2] - boxes[r.occluder].centre[:2]
        if np.linalg.norm(d) > 1e-9:
            away += wi * d / np.linalg.norm(d)
    if np.linalg.norm(away) < 1e-9:
        away = np.array([1.0, 0.0])
    away /= np.linalg.norm(away)
    a = math.radians(azimuth_deg)
    away = np.array([math.cos(a) * away[0] - math.sin(a) * away[1], math.sin(a) * away[0] + math.cos(a) * away[1]])
    el = math.radians(elevation_deg)
    eye = centre + distance * np.array([away[0] * math.cos(el), away[1] * math.cos(el), math.sin(el)])
    return eye, centre


def initial_controls(q0: np.ndarray, q_goal: np.ndarray | None, cfg: ViewOptimizerConfig) -> np.ndarray:
    """Controls (T * 7,) of a straight joint-space line from ``q0`` towards ``q_goal`` (7,),
    as far as the speed bound allows over the horizon (zeros without a goal)."""
    if q_goal is None:
        return np.zeros(cfg.horizon * 7)
    v = (np.asarray(q_goal) - np.asarray(q0)) / (cfg.horizon * cfg.step_s)
    v = np.clip(v, -cfg.max_joint_speed, cfg.max_joint_speed)
    return np.tile(v, cfg.horizon)
