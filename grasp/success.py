"""Grasp success test (thesis 2.2.3) and the outcome record of one attempt.

Success conditions
------------------
After the hold, with ``z`` the height of the target's canonical origin:

1. the target is lifted: ``z_after - z_before > min_rise_m`` (0.1 m);
2. it is static: ``|v| < max_linear_speed`` (0.1 m/s) and ``|w| < max_angular_speed``
   (0.2 rad/s), where v and w are the target's mean velocities over the last
   ``velocity_window_s`` (0.05 s) of the hold, from its pose change. PhysX's reported body
   velocity is not used: on an object squeezed between the fingers it carries a solver
   residual (0.1-0.8 rad/s, growing with the grip force, on a can whose pose changes by
   less than 1e-3 rad/s), which would fail grasps that hold perfectly still; it is kept
   in the record as ``target_reported_*``;
3. no other object has fallen over: the angle between its canonical up axis and world +z
   is ``< tilt_limit_deg`` (18 deg = 0.1 pi) for every other object. Slight collisions
   with neighbours are allowed (the thesis counts only knocked-over objects).

Failure reasons
---------------
``no_candidate`` (the sampler found no valid grasp), ``ik_failed`` (no candidate had an IK
solution), ``planning_failed`` (IK existed but no collision-free path, or the lift could
not be planned after closing), ``collision_on_approach`` (the attempt failed and before
the gripper closed the target had been pushed ``approach_push_m`` / tilted
``approach_tilt_deg`` or more, or a neighbour had been pushed that far or knocked
over), ``neighbour_knocked_over``, ``slipped`` (target not lifted high enough or still
moving), ``not_in_twin`` (recon: the reconstruction has no object for the target),
``crashed`` (an exception; the traceback is kept).

:func:`judge` is the pure test on measured values; :func:`measure` reads them from a
world; :class:`GraspOutcome` is what the benchmark stores per attempt.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from data.conventions import tilt_deg
from data.rotations import rotation_angle
from grasp.config import SuccessConfig

if TYPE_CHECKING:
    from grasp.world import GraspWorld

NO_CANDIDATE = "no_candidate"
IK_FAILED = "ik_failed"
PLANNING_FAILED = "planning_failed"
COLLISION_ON_APPROACH = "collision_on_approach"
SLIPPED = "slipped"
NEIGHBOUR_KNOCKED_OVER = "neighbour_knocked_over"
NOT_IN_TWIN = "not_in_twin"
CRASHED = "crashed"
FAILURE_REASONS: tuple[str, ...] = (NO_CANDIDATE, IK_FAILED, PLANNING_FAILED, COLLISION_ON_APPROACH, SLIPPED,
                                    NEIGHBOUR_KNOCKED_OVER, NOT_IN_TWIN, CRASHED)


@dataclass
class GraspMeasurement:
    """What the success test looks at, measured in the world (metres, m/s, rad/s, deg).

    ``target_rise_m``: z change of the target from the attempt's start to the end of the
    hold; ``target_linear_speed`` / ``target_angular_speed``: its speeds then (from the pose
    change over the velocity window); ``target_reported_linear_speed`` /
    ``target_reported_angular_speed``: PhysX's body velocity then (recorded only);
    ``neighbour_tilts_deg``: instance id -> tilt of every other object then.
    ``approach_target_push_m`` / ``approach_target_tilt_deg``: displacement and tilt change
    of the target just before closing; ``approach_neighbour_push_m``: largest displacement
    of another object then; ``approach_neighbour_tilts_deg``: their tilts then.
    """

    target_rise_m: float
    target_linear_speed: float
    target_angular_speed: float
    neighbour_tilts_deg: dict[int, float] = field(default_factory=dict)
    approach_target_push_m: float = 0.0
    approach_target_tilt_deg: float = 0.0
    approach_neighbour_push_m: float = 0.0
    approach_neighbour_tilts_deg: dict[int, float] = field(default_factory=dict)
    target_reported_linear_speed: float = 0.0
    target_reported_angular_speed: float = 0.0

    def __post_init__(self) -> None:
        for name in ("target_rise_m", "target_linear_speed", "target_angular_speed", "approach_target_push_m",
                     "approach_target_tilt_deg", "approach_neighbour_push_m"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise ValueError(f"GraspMeasurement.{name} is not finite ({v}): the simulation blew up?")
            setattr(self, name, v)
        self.neighbour_tilts_deg = {int(k): float(v) for k, v in self.neighbour_tilts_deg.items()}
        self.approach_neighbour_tilts_deg = {int(k): float(v) for k, v in self.approach_neighbour_tilts_deg.items()}

    @property
    def max_neighbour_tilt_deg(self) -> float:
        return max(self.neighbour_tilts_deg.values(), default=0.0)


def knocked_over(tilts_deg: Mapping[int, float], cfg: SuccessConfig) -> list[int]:
    """Instance ids whose tilt is ``>= tilt_limit_deg`` (sorted)."""
    return sorted(int(i) for i, t in tilts_deg.items() if t >= cfg.tilt_limit_deg)


def judge(m: GraspMeasurement, cfg: SuccessConfig | None = None) -> tuple[bool, str | None]:
    """(success, failure reason or None) of an executed grasp, thesis 2.2.3."""
    cfg = cfg or SuccessConfig()
    lifted = m.target_rise_m > cfg.min_rise_m
    static = m.target_linear_speed < cfg.max_linear_speed and m.target_angular_speed < cfg.max_angular_speed
    fallen = knocked_over(m.neighbour_tilts_deg, cfg)
    if lifted and static and not fallen:
        return True, None
    disturbed = (m.approach_target_push_m >= cfg.approach_push_m
                 or m.approach_target_tilt_deg >= cfg.approach_tilt_deg
                 or m.approach_neighbour_push_m >= cfg.approach_push_m
                 or bool(knocked_over(m.approach_neighbour_tilts_deg, cfg)))
    if disturbed:
        return False, COLLISION_ON_APPROACH
    if fallen:
        return False, NEIGHBOUR_KNOCKED_OVER
    return False, SLIPPED


# ============================================================================ measuring in a world


@dataclass
class ApproachState:
    """Disturbance of the scene just before closing (see :class:`GraspMeasurement`)."""

    target_push_m: float
    target_tilt_deg: float
    neighbour_push_m: float
    neighbour_tilts_deg: dict[int, float]


def measure_approach(world: GraspWorld, target_id: int) -> ApproachState:
    """How far the target and the others moved since the attempt started (call before closing)."""
    start = world.start_poses
    push = {i: float(np.linalg.norm(world.object_pose(i)[:3, 3] - start[i][:3, 3])) for i in start}
    tilt0 = tilt_deg(start[target_id][:3, :3])
    others = [i for i in start if i != target_id]
    return ApproachState(
        target_push_m=push[target_id],
        target_tilt_deg=abs(world.object_tilt_deg(target_id) - tilt0),
        neighbour_push_m=max((push[i] for i in others), default=0.0),
        neighbour_tilts_deg={i: world.object_tilt_deg(i) for i in others},
    )


def pose_velocity(T0: np.ndarray, T1: np.ndarray, dt: float) -> tuple[float, float]:
    """Mean (linear m/s, angular rad/s) speed of a body that moved from pose ``T0`` to ``T1``
    (4x4, world) in ``dt`` seconds."""
    if not dt > 0:
        raise ValueError(f"pose_velocity: dt must be positive, got {dt}")
    angle = rotation_angle(np.asarray(T0)[:3, :3], np.asarray(T1)[:3, :3])
    return float(np.linalg.norm(np.asarray(T1)[:3, 3] - np.asarray(T0)[:3, 3])) / dt, angle / dt


def measure(world: GraspWorld, target_id: int, approach: ApproachState | None, pose_before: np.ndarray,
            window_s: float) -> GraspMeasurement:
    """The success test's inputs in ``world`` now (call at the end of the hold).

    ``pose_before`` is the target's pose ``window_s`` seconds earlier.
    """
    z0 = world.start_poses[target_id][2, 3]
    T = world.object_pose(target_id)
    lin, ang = pose_velocity(pose_before, T, window_s)
    v, w = world.object_velocity(target_id)
    a = approach or ApproachState(0.0, 0.0, 0.0, {})
    return GraspMeasurement(
        target_rise_m=float(T[2, 3] - z0),
        target_linear_speed=lin,
        target_angular_speed=ang,
        target_reported_linear_speed=float(np.linalg.norm(v)),
        target_reported_angular_speed=float(np.linalg.norm(w)),
        neighbour_tilts_deg={i: world.object_tilt_deg(i) for i in world.start_poses if i != target_id},
        approach_target_push_m=a.target_push_m,
        approach_target_tilt_deg=a.target_tilt_deg,
        approach_neighbour_push_m=a.neighbour_push_m,
        approach_neighbour_tilts_deg=a.neighbour_tilts_deg,
    )


# ============================================================================ the outcome record


@dataclass
class GraspOutcome:
    """Everything recorded about one attempt (JSON-serialisable via :meth:`to_dict`).

    Identity: ``scene_id``, ``target_id`` (instance id in the original scene),
    ``category``, ``method``. Result: ``success``, ``reason`` (None on success, else one
    of :data:`FAILURE_REASONS`), ``message`` (what failed, in words), ``stage`` (the last
    stage reached: explore, sample, plan, approach, close, lift, hold; replay for a
    transferred trajectory; match / twin-<stage> when recon stopped before the replay).
    Measured values:
    ``measurement`` (:class:`GraspMeasurement` as a dict, None when nothing was
    executed), ``knocked_over`` (instance ids). Search: ``n_candidates`` (valid antipodal
    candidates), ``n_tried`` (planned before one succeeded), ``grasp_pose`` (4x4 nested
    lists, world TCP frame), ``grasp_cost``, ``grasp_width`` (m). Time: ``sim_time_s``
    (simulated seconds of the attempt), ``wall_s`` (seconds), ``timings`` (stage ->
    seconds). ``twin`` holds the twin-world outcome of the recon method (dict), ``extra``
    anything method specific; ``traceback`` a crash's traceback.
    """

    scene_id: str
    target_id: int
    category: str
    method: str
    success: bool = False
    reason: str | None = None
    message: str = ""
    stage: str = ""
    measurement: dict[str, Any] | None = None
    knocked_over: list[int] = field(default_factory=list)
    n_candidates: int = 0
    n_tried: int = 0
    grasp_pose: list[list[float]] | None = None
    grasp_cost: float | None = None
    grasp_width: float | None = None
    sim_time_s: float = 0.0
    wall_s: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)
    twin: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    traceback: str | None = None

    def __post_init__(self) -> None:
        if self.reason is not None and self.reason not in FAILURE_REASONS:
            raise ValueError(f"GraspOutcome.reason must be None or one of {FAILURE_REASONS}, got {self.reason!r}")
        if self.success and self.reason is not None:
            raise ValueError(f"GraspOutcome: a success has no failure reason, got {self.reason!r}")

    def fail(self, reason: str, message: str = "") -> GraspOutcome:
        """Mark as failed with ``reason`` (returns self)."""
        if reason not in FAILURE_REASONS:
            raise ValueError(f"unknown failure reason {reason!r}; expected one of {FAILURE_REASONS}")
        self.success, self.reason, self.message = False, reason, message
        return self

    def judge(self, m: GraspMeasurement, cfg: SuccessConfig) -> GraspOutcome:
        """Fill in the result from a measurement (returns self)."""
        self.success, self.reason = judge(m, cfg)
        self.measurement = dataclasses.asdict(m)
        self.knocked_over = knocked_over(m.neighbour_tilts_deg, cfg)
        if not self.success:
            self.message = _describe(m, cfg, self.reason)
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> GraspOutcome:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"GraspOutcome: unknown fields {sorted(unknown)}")
        return cls(**dict(d))


def _describe(m: GraspMeasurement, cfg: SuccessConfig, reason: str | None) -> str:
    parts = [f"rise {m.target_rise_m:.3f} m (need > {cfg.min_rise_m})",
             f"speed {m.target_linear_speed:.3f} m/s, {m.target_angular_speed:.3f} rad/s",
             f"max neighbour tilt {m.max_neighbour_tilt_deg:.1f} deg"]
    if reason == COLLISION_ON_APPROACH:
        parts.append(f"before closing: target pushed {m.approach_target_push_m:.3f} m / tilted "
                     f"{m.approach_target_tilt_deg:.1f} deg, neighbours pushed up to {m.approach_neighbour_push_m:.3f} m")
    return "; ".join(parts)
