"""Grasp execution: candidate search, PD tracking of planned trajectories, recording, replay.

Pipeline of one attempt (thesis 2.3.2), given a :class:`PlanningScene` (a labelled cloud
with normals, where the target's points are known):

1. antipodal candidates on the cloud (:class:`grasp.antipodal.AntipodalSampler`), minus
   those whose open gripper would sweep through the target on the straight approach;
2. in cost order, up to ``ExecutionConfig.max_candidates``: plan the pre-grasp (IK +
   RRTConnect, ``pregrasp_distance`` back along the approach), the straight approach
   (the target's own cloud ignored: the fingers pass within millimetres of it) and,
   with the target attached at its predicted place, the lift; the first candidate for
   which all three plan is executed;
3. execute: pre-grasp, approach, settle, close (fixed duration), attach the target for
   planning at its pose after closing, plan and execute the lift (``lift_height``), hold;
4. judge (:mod:`grasp.success`).

Execution is PD tracking at the physics rate: the planned samples (``time_step`` apart)
are interpolated linearly to every physics step, and every command sent (arm position and
velocity targets, finger target) is recorded in a :class:`JointTrajectory`, which
:func:`replay` sends again, step for step, to another world.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from data.atomic import write_text_atomic
from data.jsonio import read_json
from data.rotations import project_to_rotation
from grasp.antipodal import AntipodalSampler, GraspCandidate
from grasp.config import ExecutionConfig, SuccessConfig
from grasp.gripper import PANDA_GRIPPER, GripperGeometry
from grasp.planner import STATUS_IK_FAILED, GraspPlanner, Trajectory
from grasp.robot import FINGER_MAX
from grasp.success import (
    IK_FAILED,
    NO_CANDIDATE,
    PLANNING_FAILED,
    ApproachState,
    GraspMeasurement,
    GraspOutcome,
    measure,
    measure_approach,
)

if TYPE_CHECKING:
    from grasp.world import GraspWorld

TARGET_CLOUD = "target"
"""Planner cloud name of the target's points (ignored on the approach and the lift)."""
SCENE_CLOUD = "scene"
"""Planner cloud name of every other object's points."""


# ============================================================================ recorded commands


@dataclass
class JointTrajectory:
    """The complete command sequence sent to the robot, one row per physics step.

    ``timestep`` (s) of the physics steps; ``arm_targets`` (N, 7) rad and
    ``arm_velocities`` (N, 7) rad/s: the PD targets of the seven arm joints;
    ``finger_targets`` (N,) m: the target of each finger joint; ``phases``: (name, first
    row) in order. Row k is applied before physics step k of the attempt.
    """

    timestep: float
    arm_targets: np.ndarray
    arm_velocities: np.ndarray
    finger_targets: np.ndarray
    phases: list[tuple[str, int]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.arm_targets = np.asarray(self.arm_targets, dtype=np.float64).reshape(-1, 7)
        self.arm_velocities = np.asarray(self.arm_velocities, dtype=np.float64).reshape(-1, 7)
        self.finger_targets = np.asarray(self.finger_targets, dtype=np.float64).reshape(-1)
        n = len(self.arm_targets)
        if len(self.arm_velocities) != n or len(self.finger_targets) != n:
            raise ValueError(f"JointTrajectory: arm_targets ({n}), arm_velocities ({len(self.arm_velocities)}) "
                             f"and finger_targets ({len(self.finger_targets)}) must have the same length")
        if not (np.all(np.isfinite(self.arm_targets)) and np.all(np.isfinite(self.arm_velocities))
                and np.all(np.isfinite(self.finger_targets))):
            raise ValueError("JointTrajectory: commands contain NaN or inf")
        if not self.timestep > 0:
            raise ValueError(f"JointTrajectory.timestep must be positive, got {self.timestep}")
        self.phases = [(str(name), int(start)) for name, start in self.phases]

    def __len__(self) -> int:
        return len(self.finger_targets)

    @property
    def duration(self) -> float:
        return len(self) * self.timestep

    def phase_slice(self, name: str) -> slice:
        """Rows of phase ``name``; ``KeyError`` if absent."""
        for k, (n, start) in enumerate(self.phases):
            if n == name:
                stop = self.phases[k + 1][1] if k + 1 < len(self.phases) else len(self)
                return slice(start, stop)
        raise KeyError(f"no phase {name!r}; phases: {[n for n, _ in self.phases]}")

    def to_dict(self) -> dict[str, Any]:
        # Python floats print as their shortest round-trip repr: JSON keeps them exactly.
        return {"timestep": self.timestep, "arm_targets": self.arm_targets.tolist(),
                "arm_velocities": self.arm_velocities.tolist(), "finger_targets": self.finger_targets.tolist(),
                "phases": [list(p) for p in self.phases]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> JointTrajectory:
        missing = {"timestep", "arm_targets", "arm_velocities", "finger_targets"} - set(d)
        if missing:
            raise ValueError(f"JointTrajectory: missing fields {sorted(missing)}")
        return cls(float(d["timestep"]), np.asarray(d["arm_targets"], dtype=np.float64),
                   np.asarray(d["arm_velocities"], dtype=np.float64),
                   np.asarray(d["finger_targets"], dtype=np.float64),
                   [tuple(p) for p in d.get("phases", [])])

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write JSON atomically."""
        return write_text_atomic(path, json.dumps(self.to_dict()))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> JointTrajectory:
        raw = read_json(path, "joint trajectory")
        try:
            return cls.from_dict(raw)
        except (KeyError, ValueError, TypeError) as e:
            raise ValueError(f"{path}: not a joint trajectory ({e})") from None


class Executor:
    """Sends commands to ``world``'s robot one physics step at a time and records them."""

    def __init__(self, world: GraspWorld):
        self.world = world
        q = world.robot.get_qpos()
        self._arm = q[:7].copy()
        self._finger = float(q[7])
        self._rows_q: list[np.ndarray] = []
        self._rows_v: list[np.ndarray] = []
        self._rows_f: list[float] = []
        self._phases: list[tuple[str, int]] = []

    @property
    def steps(self) -> int:
        return len(self._rows_f)

    def phase(self, name: str) -> None:
        """Start a named phase at the next command."""
        self._phases.append((name, self.steps))

    def command(self, arm: np.ndarray, arm_vel: np.ndarray, finger: float) -> None:
        """Apply one set of targets, step the physics once, record them."""
        apply_command(self.world, arm, arm_vel, finger)
        self._arm = np.asarray(arm, dtype=np.float64).copy()
        self._finger = float(finger)
        self._rows_q.append(self._arm)
        self._rows_v.append(np.asarray(arm_vel, dtype=np.float64).copy())
        self._rows_f.append(self._finger)

    def follow(self, traj: Trajectory, finger: float | None = None) -> None:
        """Track a planned arm trajectory (interpolated to the physics rate), fingers fixed."""
        f = self._finger if finger is None else float(finger)
        for q, v in zip(*interpolate_to_steps(traj, self.world.timestep), strict=True):
            self.command(q, v, f)

    def hold(self, seconds: float, finger: float | None = None) -> None:
        """Keep the last arm target (zero velocity) for ``seconds``; optionally move the fingers."""
        f = self._finger if finger is None else float(finger)
        zero = np.zeros(7)
        for _ in range(int(round(seconds / self.world.timestep))):
            self.command(self._arm, zero, f)

    def close_gripper(self, speed: float, duration: float, squeeze_target: float) -> None:
        """Ramp the finger target from its current value towards ``max(squeeze_target, 0)``
        at ``speed`` (m/s), then hold ``squeeze_target``; ``duration`` seconds in all, arm held."""
        dt = self.world.timestep
        n_total = int(round(duration / dt))
        floor = max(squeeze_target, 0.0)
        ramp = self._finger - speed * dt * np.arange(1, n_total + 1)
        ramp = np.where(ramp <= floor, squeeze_target, ramp)
        zero = np.zeros(7)
        for f in ramp:
            self.command(self._arm, zero, float(f))

    def trajectory(self) -> JointTrajectory:
        """Everything commanded so far."""
        n = self.steps
        return JointTrajectory(self.world.timestep, np.asarray(self._rows_q).reshape(n, 7),
                               np.asarray(self._rows_v).reshape(n, 7), np.asarray(self._rows_f), list(self._phases))


def interpolate_to_steps(traj: Trajectory, timestep: float) -> tuple[np.ndarray, np.ndarray]:
    """Targets for each physics step while tracking ``traj``: ((S, 7) positions, (S, 7) velocities).

    Step k (k = 0..S-1) gets the trajectory at time ``(k + 1) * timestep``, the end of that
    step, linearly interpolated between samples and clamped at the goal; S = ceil(duration /
    timestep). When the time steps agree these are exactly the samples after the first.
    """
    if not traj.ok or len(traj.positions) < 2:
        raise ValueError(f"cannot execute a trajectory with status {traj.status!r} ({traj.message})")
    n = max(int(np.ceil(traj.duration / timestep - 1e-9)), 1)
    t = np.minimum(np.arange(1, n + 1) * timestep, traj.duration) / traj.time_step
    if abs(traj.time_step - timestep) < 1e-12:
        idx = np.minimum(np.arange(1, n + 1), len(traj.positions) - 1)
        return traj.positions[idx], traj.velocities[idx]
    i0 = np.minimum(np.floor(t).astype(int), len(traj.positions) - 2)
    w = (t - i0)[:, None]
    q = traj.positions[i0] * (1 - w) + traj.positions[i0 + 1] * w
    v = traj.velocities[i0] * (1 - w) + traj.velocities[i0 + 1] * w
    return q, v


def apply_command(world: GraspWorld, arm: np.ndarray, arm_vel: np.ndarray, finger: float) -> None:
    """Set the arm's PD targets (rad, rad/s) and both finger targets (m), then step once.

    The finger target is set on the joint drives directly: unlike
    :meth:`PandaRobot.set_finger_target` it may lie below the closed position, so that a
    closing drive pushes with its force limit (the joint limit holds the finger).
    """
    robot = world.robot
    robot.set_arm_target(arm, arm_vel)
    f = float(min(finger, FINGER_MAX))
    for j in robot.finger_joints:
        j.set_drive_target(f)
    world.step(1)


def replay(world: GraspWorld, commands: JointTrajectory, start: int = 0, stop: int | None = None) -> None:
    """Send rows ``start:stop`` of ``commands`` to ``world`` step by step, exactly as they were first sent."""
    if abs(commands.timestep - world.timestep) > 1e-12:
        raise ValueError(f"joint trajectory recorded at {commands.timestep} s per step cannot be replayed in a "
                         f"world stepping {world.timestep} s")
    rows = slice(start, len(commands) if stop is None else stop)
    for q, v, f in zip(commands.arm_targets[rows], commands.arm_velocities[rows], commands.finger_targets[rows],
                       strict=True):
        apply_command(world, q, v, float(f))


# ============================================================================ planning scene


@dataclass
class TargetGeometry:
    """What the planner attaches to the TCP once the target is held.

    Either ``mesh_path`` (an OBJ in the object's frame, metres) placed at ``T_world_object``,
    or a box of ``box_size`` (3,) m centred at ``T_world_object`` (axes its columns).
    """

    T_world_object: np.ndarray
    mesh_path: str | None = None
    box_size: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.T_world_object = np.asarray(self.T_world_object, dtype=np.float64)
        if (self.mesh_path is None) == (self.box_size is None):
            raise ValueError("TargetGeometry needs exactly one of mesh_path and box_size")

    def attach(self, planner: GraspPlanner, T_world_tcp: np.ndarray, qpos: np.ndarray,
               T_world_object: np.ndarray | None = None) -> None:
        """Attach to the TCP link at configuration ``qpos`` (9,), the TCP at ``T_world_tcp``."""
        T_obj = self.T_world_object if T_world_object is None else np.asarray(T_world_object, dtype=np.float64)
        T_tcp_obj = np.linalg.inv(T_world_tcp) @ T_obj
        # a rigid transform again (numerical noise would fail the planner's rotation check)
        T_tcp_obj[:3, :3] = project_to_rotation(T_tcp_obj[:3, :3])
        if self.mesh_path is not None:
            planner.attach_mesh(self.mesh_path, T_tcp_obj, qpos)
        else:
            planner.attach_box(np.asarray(self.box_size), T_tcp_obj, qpos)

    @classmethod
    def voxels_of(cls, points_world: np.ndarray, voxel: float) -> TargetGeometry:
        """A mesh of one ``voxel``-sized cube per point (N, 3) (world frame): the observed
        part of an object, as exact as the cloud (a box around a mug with its handle reaches
        into the neighbours when it is lifted). Written into a per-process temporary folder."""
        import trimesh

        p = np.asarray(points_world, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise ValueError(f"voxels_of needs (N>0, 3) points, got shape {p.shape}")
        cube = trimesh.creation.box(extents=(voxel, voxel, voxel))
        v = (cube.vertices[None] + p[:, None]).reshape(-1, 3)
        f = (cube.faces[None] + 8 * np.arange(len(p))[:, None, None]).reshape(-1, 3)
        path = Path(_mesh_dir()) / f"voxels-{next(_COUNTER):06d}.obj"
        trimesh.Trimesh(v, f, process=False).export(path)
        return cls(np.eye(4), mesh_path=str(path))

    @classmethod
    def box_around(cls, points_world: np.ndarray, R_world_box: np.ndarray | None = None,
                   min_size: float = 0.005) -> TargetGeometry:
        """The box around ``points_world`` (N, 3) with axes ``R_world_box`` (default: world axes)."""
        p = np.asarray(points_world, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise ValueError(f"box_around needs (N>0, 3) points, got shape {p.shape}")
        R = np.eye(3) if R_world_box is None else np.asarray(R_world_box, dtype=np.float64)
        local = p @ R
        lo, hi = local.min(0), local.max(0)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = R @ ((lo + hi) / 2)
        return cls(T, box_size=np.maximum(hi - lo, min_size))


@dataclass
class PlanningScene:
    """The planner's view of a scene: a voxelised cloud with normals and labels.

    ``points`` / ``normals`` (N, 3) world; ``labels`` (N,) int: instance ids of the world
    it came from, 0 the table, -1 unknown; ``target_id`` the target's label; ``table``
    the :class:`data.scene_spec.TableSpec` (a box obstacle for the planner);
    ``target_geometry`` what to attach once the target is held.
    """

    points: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    target_id: int
    table: Any
    target_geometry: TargetGeometry

    def __post_init__(self) -> None:
        n = len(self.points)
        if self.normals.shape != (n, 3) or self.labels.shape != (n,):
            raise ValueError(f"PlanningScene: points {self.points.shape}, normals {self.normals.shape} and "
                             f"labels {self.labels.shape} disagree")

    @property
    def target_mask(self) -> np.ndarray:
        return self.labels == self.target_id

    def target_alone(self) -> PlanningScene:
        """The same scene with only the target and the table."""
        keep = self.target_mask | (self.labels == 0)
        return PlanningScene(self.points[keep], self.normals[keep], self.labels[keep], self.target_id, self.table,
                             self.target_geometry)

    @property
    def obstacle_mask(self) -> np.ndarray:
        """Points of the other objects (the table is a box, unknown points stay obstacles)."""
        return (self.labels != self.target_id) & (self.labels != 0)

    def configure(self, planner: GraspPlanner, scene_resolution: float | None = None) -> None:
        """Give ``planner`` the table box and the two clouds (target, everything else);
        ``scene_resolution`` (m) overrides the octree voxel of the others' cloud."""
        t = self.table
        planner.set_table(top_z=t.top_z, size=t.size, thickness=t.thickness)
        target = self.points[self.target_mask]
        others = self.points[self.obstacle_mask]
        for name, pts, res in ((TARGET_CLOUD, target, None), (SCENE_CLOUD, others, scene_resolution)):
            if len(pts):
                planner.set_point_cloud(pts, name=name, resolution=res)
            else:
                planner.remove_point_cloud(name)


def foreign_between(candidate: GraspCandidate, points: np.ndarray,
                    gripper: GripperGeometry = PANDA_GRIPPER) -> bool:
    """Are any of ``points`` (N, 3; another object's) in the open gripper's closing region?"""
    T = candidate.pose_world
    q = (np.asarray(points) - T[:3, 3]) @ T[:3, :3]
    return bool(gripper.closing_region().contains(q).any())


def sweep_collides(candidate: GraspCandidate, points: np.ndarray, distance: float, margin: float,
                   gripper: GripperGeometry = PANDA_GRIPPER) -> bool:
    """Does the open gripper hit any of ``points`` (N, 3) on its way from ``distance`` m
    back along the approach to ``candidate.pose_world``? The end pose itself is the
    sampler's business; this sweeps the finger and palm boxes backwards along z."""
    T = candidate.pose_world
    q = (np.asarray(points) - T[:3, 3]) @ T[:3, :3]
    for box in gripper.solid_boxes():
        lo = box.lo - margin
        hi = box.hi + margin
        lo = np.array([lo[0], lo[1], lo[2] - distance])
        if np.any(np.all((q >= lo) & (q <= hi), axis=1)):
            return True
    return False


# ============================================================================ candidate search


@dataclass
class GraspPlan:
    """A candidate whose pre-grasp and approach planned (and, if checked, its lift)."""

    candidate: GraspCandidate
    index: int
    pregrasp: Trajectory
    approach: Trajectory


@dataclass
class SearchResult:
    """:func:`plan_grasp`'s answer: the plan or the failure reason, and counts."""

    plan: GraspPlan | None
    n_candidates: int
    n_tried: int
    reason: str | None = None
    message: str = ""
    rejections: dict[str, int] = field(default_factory=dict)
    graspable_alone: bool | None = None
    """For ``no_candidate``: whether the target alone (neighbours removed) has candidates."""


def _with_arm(q_full: np.ndarray, arm: np.ndarray, finger: float | None = None) -> np.ndarray:
    q = np.asarray(q_full, dtype=np.float64).copy()
    q[:7] = arm
    if finger is not None:
        q[7:] = finger
    return q


@contextlib.contextmanager
def holding(planner: GraspPlanner, scene: PlanningScene, T_world_tcp: np.ndarray, qpos: np.ndarray,
            cfg: ExecutionConfig, T_world_object: np.ndarray | None = None) -> Iterator[None]:
    """The planner set up for the lift straight up, restored afterwards: the target attached
    at configuration ``qpos`` (9,); no table box (the held object rests on it at the start,
    moving up cannot hit it); the others' cloud on a ``lift_cloud_resolution`` octree (the
    5 mm one reaches up to a voxel beyond the points, into the 5 mm gaps the scene sampler
    leaves between neighbours)."""
    scene.target_geometry.attach(planner, T_world_tcp, qpos, T_world_object)
    scene.configure(planner, scene_resolution=cfg.lift_cloud_resolution)
    planner.remove_obstacle("table")
    try:
        yield
    finally:
        planner.detach()
        scene.configure(planner)


def sample_candidates(sampler: AntipodalSampler, scene: PlanningScene,
                      cfg: ExecutionConfig) -> tuple[list[GraspCandidate], dict[str, int]]:
    """Valid antipodal candidates of the target over up to ``cfg.sample_rounds`` sampler
    rounds (seeds ``seed, seed + 1, ...``), ranked as :meth:`AntipodalSampler.sample` ranks
    one round (cost, then more contact points, then generation order); and the summed
    rejection counts."""
    base = sampler.config
    variant = base.cost
    ranked: list[tuple[float, int, int, GraspCandidate]] = []
    rejections: dict[str, int] = {}
    rounds = 0
    for r in range(cfg.sample_rounds):
        rounds += 1
        s = AntipodalSampler(dataclasses.replace(base, seed=base.seed + r), sampler.gripper)
        batch = s.propose(scene.points, scene.normals, scene.target_mask, float(scene.table.top_z))
        for k, v in batch.rejection_counts().items():
            rejections[k] = rejections.get(k, 0) + v
        if variant == "between_fingers":
            cost, counted = batch.cost_between_fingers, batch.n_between
        else:
            cost, counted = batch.cost_contact_patch, batch.n_contact
        aligned = -cost >= cfg.min_alignment * np.maximum(counted, 1)
        rejections["misaligned"] = rejections.get("misaligned", 0) + int((batch.valid & ~aligned).sum())
        for k in np.flatnonzero(batch.valid & aligned):
            cand = GraspCandidate(batch.poses[k].copy(), float(batch.width[k]), float(cost[k]),
                                  int(batch.n_contact[k]), int(batch.n_between[k]),
                                  float(batch.cost_between_fingers[k]), float(batch.cost_contact_patch[k]))
            ranked.append((cand.cost, -cand.n_contact_points, len(ranked), cand))
        if len(ranked) >= cfg.min_valid_candidates or len(batch) == 0:
            break
    rejections["rounds"] = rounds
    ranked.sort(key=lambda t: t[:3])
    return [t[3] for t in ranked], rejections


def plan_grasp(planner: GraspPlanner, scene: PlanningScene, q_start: np.ndarray, sampler: AntipodalSampler,
               cfg: ExecutionConfig, candidates: list[GraspCandidate] | None = None) -> SearchResult:
    """Sample candidates on ``scene`` and plan them in cost order until one works.

    ``planner`` must be configured with ``scene`` (:meth:`PlanningScene.configure`).
    ``candidates``: ranked grasps proposed elsewhere (a learned grasp network) to plan
    instead of the sampler's; they pass the same checks (``cfg``) and the planner.
    """
    proposed = candidates is not None
    if proposed:
        candidates, rejections = list(candidates), {}
    else:
        candidates, rejections = sample_candidates(sampler, scene, cfg)
    n_valid = len(candidates)
    if cfg.reject_foreign_between and candidates:
        from scipy.spatial import cKDTree

        others = scene.points[scene.obstacle_mask]
        if len(others):
            tree = cKDTree(others)
            reach = sampler.gripper.bounding_radius()
            kept = [c for c in candidates
                    if not foreign_between(c, others[tree.query_ball_point(c.pose_world[:3, 3], reach)], sampler.gripper)]
            rejections["foreign_between"] = len(candidates) - len(kept)
            candidates = kept
    if cfg.check_approach_sweep:
        target = scene.points[scene.target_mask]
        d = planner.config.pregrasp_distance
        kept = [c for c in candidates if not sweep_collides(c, target, d, cfg.sweep_margin, sampler.gripper)]
        rejections["sweep_collides"] = len(candidates) - len(kept)
        candidates = kept
    if not candidates and proposed:
        msg = f"none of the {n_valid} proposed candidates passed the checks ({rejections})"
        return SearchResult(None, n_valid, 0, NO_CANDIDATE, msg, rejections)
    if not candidates:
        alone = scene.target_alone()
        graspable = bool(sample_candidates(sampler, alone, cfg)[0]) if n_valid == 0 else True
        why = "" if graspable else "; none even without the neighbours: the target offers no antipodal grasp"
        msg = f"no valid antipodal candidate{why} ({rejections})"
        result = SearchResult(None, n_valid, 0, NO_CANDIDATE, msg, rejections)
        result.graspable_alone = graspable
        return result
    failures: list[tuple[str, str]] = []
    tried = 0
    for k, cand in enumerate(candidates[:cfg.max_candidates]):
        tried += 1
        pre = planner.plan_pregrasp(cand.pose_world, q_start)
        if not pre.ok:
            failures.append((pre.status, f"pre-grasp: {pre.message}"))
            continue
        q_pre = _with_arm(q_start, pre.final)
        appr = planner.plan_approach(cand.pose_world, q_pre, ignore_clouds=[TARGET_CLOUD])
        if not appr.ok:
            status = STATUS_IK_FAILED if appr.unreachable else appr.status
            failures.append((status, f"approach: {appr.message}"))
            continue
        if cfg.check_lift_before:
            q_grasp = _with_arm(q_pre, appr.final, finger=min(cand.width / 2, FINGER_MAX))
            with holding(planner, scene, planner.fk(q_grasp), q_grasp, cfg):
                lift = planner.plan_lift(q_grasp, ignore_clouds=[TARGET_CLOUD])
            if not lift.ok:
                failures.append((lift.status, f"lift: {lift.message}"))
                continue
        return SearchResult(GraspPlan(cand, k, pre, appr), n_valid, tried, None, "", rejections)
    all_ik = all(s == STATUS_IK_FAILED for s, _ in failures)
    reason = IK_FAILED if all_ik else PLANNING_FAILED
    summary: dict[str, int] = {}
    for _, m in failures:
        key = m.split(":")[0] + ": " + m.split(":", 1)[1].strip().split(" at ")[0][:60]
        summary[key] = summary.get(key, 0) + 1
    return SearchResult(None, n_valid, tried, reason, f"{tried} candidates failed: {summary}", rejections)


# ============================================================================ one attempt


@dataclass
class AttemptResult:
    """An executed (or abandoned) attempt: its outcome and the commands sent."""

    outcome: GraspOutcome
    commands: JointTrajectory


def execute_grasp(world: GraspWorld, planner: GraspPlanner, scene: PlanningScene, plan: GraspPlan,
                  executor: Executor, target_id: int, exec_cfg: ExecutionConfig, success_cfg: SuccessConfig,
                  outcome: GraspOutcome, target_pose_now: Callable[[], np.ndarray] | None = None) -> GraspOutcome:
    """Execute a planned grasp in ``world`` (whose target is ``target_id``) and judge it.

    ``target_pose_now`` gives the held object's world pose after closing (worlds whose
    state the planner may know: the twins); without it the target is attached where the
    plan expected it.
    """
    ts = outcome.timings
    t0 = time.perf_counter()
    outcome.stage = "approach"
    executor.phase("pregrasp")
    executor.follow(plan.pregrasp)
    executor.phase("approach")
    executor.follow(plan.approach)
    executor.hold(exec_cfg.settle_before_close_s)
    approach = measure_approach(world, target_id)

    outcome.stage = "close"
    executor.phase("close")
    executor.close_gripper(exec_cfg.close_speed, exec_cfg.close_s, exec_cfg.close_target)
    ts["execute_s"] = ts.get("execute_s", 0.0) + time.perf_counter() - t0

    outcome.stage = "lift"
    t1 = time.perf_counter()
    q = world.robot.get_qpos()
    T_tcp = world.robot.tcp_pose()
    T_obj = None if target_pose_now is None else target_pose_now()
    if T_obj is None:
        # where the plan expected it: the same offset from the planned grasp pose
        T_obj = T_tcp @ np.linalg.inv(plan.candidate.pose_world) @ scene.target_geometry.T_world_object
    with holding(planner, scene, T_tcp, q, exec_cfg, T_obj):
        lift = planner.plan_lift(q, ignore_clouds=[TARGET_CLOUD])
    ts["plan_s"] = ts.get("plan_s", 0.0) + time.perf_counter() - t1
    t2 = time.perf_counter()
    if lift.ok:
        executor.phase("lift")
        executor.follow(lift)
        outcome.stage = "hold"
    # without a lift the gripper stays closed on the table and is judged as it stands
    executor.phase("hold")
    outcome.judge(hold_and_measure(world, target_id, approach, exec_cfg.hold_s, success_cfg,
                                   lambda n: executor.hold(n * world.timestep)), success_cfg)
    if not lift.ok:
        outcome.fail(PLANNING_FAILED, f"lift after closing: {lift.message}")
    ts["execute_s"] += time.perf_counter() - t2
    return outcome


def hold_and_measure(world: GraspWorld, target_id: int, approach: ApproachState, hold_s: float,
                     success_cfg: SuccessConfig, advance: Callable[[int], None]) -> GraspMeasurement:
    """Run ``advance(n_steps)`` for the hold, the last ``velocity_window_s`` separately, and
    measure; ``advance`` either commands (execution) or replays (transfer)."""
    n = int(round(hold_s / world.timestep))
    w = min(max(int(round(success_cfg.velocity_window_s / world.timestep)), 1), n)
    advance(n - w)
    before = world.object_pose(target_id)
    advance(w)
    return measure(world, target_id, approach, before, w * world.timestep)


def grasp_in_world(world: GraspWorld, scene: PlanningScene, planner: GraspPlanner, sampler: AntipodalSampler,
                   exec_cfg: ExecutionConfig, success_cfg: SuccessConfig, outcome: GraspOutcome,
                   target_id: int, executor: Executor | None = None,
                   target_pose_now: Callable[[], np.ndarray] | None = None,
                   candidates: list[GraspCandidate] | None = None) -> AttemptResult:
    """Search, execute and judge a grasp of ``target_id`` in ``world`` planned on ``scene``.

    ``executor`` continues a recording (the baseline's exploration moves come first);
    ``candidates`` replace the sampler's (:func:`plan_grasp`).
    """
    executor = executor or Executor(world)
    t0 = time.perf_counter()
    outcome.stage = "plan"
    scene.configure(planner)
    search = plan_grasp(planner, scene, world.robot.get_qpos(), sampler, exec_cfg, candidates)
    outcome.timings["plan_s"] = outcome.timings.get("plan_s", 0.0) + time.perf_counter() - t0
    outcome.n_candidates, outcome.n_tried = search.n_candidates, search.n_tried
    outcome.extra["rejections"] = search.rejections
    if search.graspable_alone is not None:
        outcome.extra["graspable_alone"] = search.graspable_alone
    if search.plan is None:
        outcome.stage = "sample" if search.reason == NO_CANDIDATE else "plan"
        outcome.fail(search.reason or PLANNING_FAILED, search.message)
    else:
        c = search.plan.candidate
        outcome.grasp_pose = c.pose_world.tolist()
        outcome.grasp_cost, outcome.grasp_width = float(c.cost), float(c.width)
        outcome.extra["candidate_index"] = search.plan.index
        execute_grasp(world, planner, scene, search.plan, executor, target_id, exec_cfg, success_cfg, outcome,
                      target_pose_now)
    outcome.sim_time_s = executor.steps * world.timestep
    return AttemptResult(outcome, executor.trajectory())


# ============================================================================ attached meshes


_MESH_DIR: tempfile.TemporaryDirectory | None = None
_MESHES: dict[tuple[str, tuple[float, float, float]], str] = {}
_COUNTER = itertools.count()


def _mesh_dir() -> str:
    """This process's temporary folder of attached meshes (removed at exit)."""
    global _MESH_DIR
    if _MESH_DIR is None:
        _MESH_DIR = tempfile.TemporaryDirectory(prefix="grasp-attached-")
    return _MESH_DIR.name


def scaled_collision_obj(model: Any, mesh_scale: np.ndarray) -> str:
    """Path of an OBJ holding ``model``'s convex collision parts (the geometry PhysX
    simulates) scaled by ``mesh_scale`` (3,), canonical frame; written once per process into
    a temporary folder. The planner attaches it, as one triangle mesh, once the object is
    held (a single convex hull would fill a mug's handle gap and touch the neighbours)."""
    import trimesh

    scale = tuple(round(float(s), 9) for s in np.asarray(mesh_scale).reshape(3))
    key = (str(model.path), scale)
    if key not in _MESHES:
        parts = [trimesh.Trimesh(m.vertices * np.asarray(scale), m.faces, process=False)
                 for m in model.collision_meshes()]
        path = Path(_mesh_dir()) / f"model-{len(_MESHES):05d}.obj"
        trimesh.util.concatenate(parts).export(path)
        _MESHES[key] = str(path)
    return _MESHES[key]
