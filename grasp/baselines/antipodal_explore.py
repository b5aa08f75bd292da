"""The simple antipodal grasping baseline (thesis 2.3.2): no twin, observations only.

Stages:

1. **Explore**: capture RGB-D + segmentation with the shoulder camera, then move the
   gripper camera to ``ExploreConfig.n_views`` viewpoints around and above the target
   (each planned with MPlib against the points observed so far, executed in the world)
   and capture there. The target is found in the simulator's ground-truth segmentation,
   as in the thesis; its centre (the mean of its observed points) aims the views. Depth is
   clean or SimKinect-noisy (:func:`data.simkinect.add_kinect_noise`, focal baseline
   ``fx * kinect_baseline_m``).
2. **Fuse**: every observed point in the world frame (robot pixels dropped), labelled
   with its instance id, voxelised to 5 mm, normals estimated from the neighbours and
   oriented towards the camera that saw them (:func:`grasp.antipodal.preprocess_cloud`).
3. **Sample, plan, execute** in the original world (:func:`grasp.executor.grasp_in_world`):
   antipodal candidates on the fused cloud, pre-grasp, straight approach, close, lift with
   the target's observed voxels attached, hold; judged by :mod:`grasp.success`.

Everything the robot is commanded, exploration included, is in the attempt's
:class:`~grasp.joint_commands.JointTrajectory`.
"""

from __future__ import annotations

import math
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from data.conventions import look_at_opencv, rot_z
from grasp.antipodal import AntipodalSampler, preprocess_cloud
from grasp.config import ExploreConfig, GraspConfig
from grasp.executor import AttemptResult, grasp_in_world
from grasp.joint_commands import Executor
from grasp.planner import GraspPlanner
from grasp.planning_scene import PlanningScene, TargetGeometry
from grasp.success import NO_CANDIDATE, GraspOutcome
from grasp.world import GraspWorld

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from data.scene_spec import SceneSpec
    from grasp.panda_assets import PandaAssets

EXPLORE_CLOUD = "observed"
"""Planner cloud name of everything observed, while exploring."""


DepthSink = Callable[[np.ndarray, np.ndarray, np.ndarray], None]
"""Receives a capture's (H, W) depth (m), its (3, 3) ``K`` and (4, 4) ``T_world_cv``."""


@dataclass
class Observation:
    """Observed points of one capture: (N, 3) world ``points``, (N,) ``labels`` (instance id,
    0 table, -1 other), the camera centre ``eye`` (3,)."""

    points: np.ndarray
    labels: np.ndarray
    eye: np.ndarray


class ObservationFuser:
    """Turns captures of ``world`` into labelled world points (robot pixels dropped)."""

    def __init__(self, world: GraspWorld, cfg: ExploreConfig, rng_key: list[int]):
        self.world, self.cfg = world, cfg
        ent = world.entity_instance_map()
        ent[int(world.sim.table.per_scene_id)] = 0
        size = max(max(ent, default=0), max(world.robot_entity_ids(), default=0)) + 1
        self._labels = np.full(size, -1, dtype=np.int64)
        for e, i in ent.items():
            self._labels[e] = i
        self._robot = np.zeros(size, dtype=bool)
        self._robot[list(world.robot_entity_ids())] = True
        self._rng_key = rng_key
        self.observations: list[Observation] = []

    def capture(self, camera: str, depth_sink: DepthSink | None = None) -> Observation:
        """Capture with ``camera`` ("shoulder" or "gripper"), keep one point per
        ``thin_voxel`` cube of the valid, non-robot pixels; ``depth_sink`` also receives the
        depth image (m, robot and invalid pixels 0), its ``K`` and ``T_world_cv``."""
        cam = self.world.robot.cameras[camera]
        depth, entity_ids = depth_and_segmentation(cam)
        K, T = cam.K, cam.pose
        if self.cfg.noisy_depth:
            from data.simkinect import add_kinect_noise

            rng = np.random.default_rng(self._rng_key + [len(self.observations)])
            depth = add_kinect_noise(depth, rng, focal_baseline=float(K[0, 0]) * self.cfg.kinect_baseline_m)
        known = entity_ids < len(self._labels)
        ids = np.where(known, entity_ids, 0)
        valid = (depth > 0) & (depth < self.cfg.max_depth) & ~self._robot[ids]
        from data.conventions import backproject

        if depth_sink is not None:
            depth_sink(np.where(valid, depth, 0.0).astype(np.float32), K, T)
        pts = backproject(depth, K)[valid].astype(np.float64)
        pts = pts @ T[:3, :3].T + T[:3, 3]
        labels = np.where(known[valid], self._labels[ids[valid]], -1)
        keep = first_per_cell(pts, self.cfg.thin_voxel)
        o = Observation(pts[keep], labels[keep], T[:3, 3].copy())
        self.observations.append(o)
        return o

    def points(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All observed (N, 3) points, (N,) labels and (N, 3) camera centres."""
        if not self.observations:
            return np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        p = np.concatenate([o.points for o in self.observations])
        lab = np.concatenate([o.labels for o in self.observations])
        eyes = np.concatenate([np.repeat(o.eye[None], len(o.points), axis=0) for o in self.observations])
        return p, lab, eyes

    def obstacle_points(self, voxel: float) -> np.ndarray:
        """Observed points off the table (the planner has the table as a box), one per
        ``voxel`` cube: the obstacles while exploring."""
        p, lab, _ = self.points()
        top = self.world.spec.table.top_z + voxel
        p = p[(lab != 0) & (p[:, 2] > top)]
        return p[first_per_cell(p, voxel)]

    def target_centre(self, target_id: int) -> np.ndarray | None:
        p, lab, _ = self.points()
        sel = lab == target_id
        return p[sel].mean(axis=0) if sel.any() else None


def depth_and_segmentation(camera) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 depth (m along the optical axis, 0 = nothing) and (H, W) uint32 entity
    ids of a :class:`grasp.robot.RobotCamera`, as its ``capture`` computes them but without
    fetching the colour picture, which the baseline does not use (a third of a CPU capture)."""
    comp = camera.component
    comp.entity.scene.update_render()
    comp.take_picture()
    position = np.asarray(comp.get_picture("Position"))
    seg = np.asarray(comp.get_picture("Segmentation"))
    depth = (-position[..., 2]).astype(np.float32)
    depth[position[..., 3] >= 1.0] = 0.0  # z-buffer at the far plane: no surface
    return depth, seg[..., 1].astype(np.uint32)


def first_per_cell(points: np.ndarray, cell: float) -> np.ndarray:
    """Sorted indices of the first of ``points`` (N, 3) in each ``cell``-sized cube.

    One point per cube of a fraction of the sampler's voxel keeps its 5 mm voxel means
    nearly unchanged while the fused cloud shrinks from millions of pixels (a 1D unique of
    packed integer keys: ~50x faster than ``np.unique(axis=0)``)."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    k = np.floor(np.asarray(points) / cell).astype(np.int64)
    k -= k.min(axis=0)
    span = k.max(axis=0) + 1
    packed = (k[:, 0] * span[1] + k[:, 1]) * span[2] + k[:, 2]
    _, first = np.unique(packed, return_index=True)
    return np.sort(first)


def tcp_pose_for_camera(world: GraspWorld, T_world_cv: np.ndarray) -> np.ndarray:
    """World TCP pose that puts the gripper camera at ``T_world_cv`` (4x4)."""
    cfg = world.robot.config
    T_hand_cv = np.asarray(cfg.gripper_camera_pose, dtype=np.float64)
    T_hand_tcp = np.eye(4)
    T_hand_tcp[2, 3] = cfg.tcp_offset
    return T_world_cv @ np.linalg.inv(T_hand_cv) @ T_hand_tcp


def view_poses(centre: np.ndarray, base_xy: np.ndarray, cfg: ExploreConfig) -> list[np.ndarray]:
    """``T_world_cv`` of the exploration views around ``centre`` (3,), facing it from the robot side."""
    to_base = np.asarray(base_xy, dtype=np.float64) - centre[:2]
    az0 = math.atan2(to_base[1], to_base[0])
    n = cfg.n_views
    offsets = [0.0] if n == 1 else list(np.linspace(-0.5, 0.5, n) * math.radians(cfg.view_azimuth_spread_deg))
    el = math.radians(cfg.view_elevation_deg)
    poses = []
    for off in offsets:
        d = np.array([math.cos(az0 + off) * math.cos(el), math.sin(az0 + off) * math.cos(el), math.sin(el)])
        poses.append(look_at_opencv(centre + cfg.view_distance * d, centre))
    return poses


def rolled(T_world_cv: np.ndarray, roll_deg: float) -> np.ndarray:
    """``T_world_cv`` (4, 4) rolled by ``roll_deg`` about its optical axis."""
    T = T_world_cv.copy()
    T[:3, :3] = T[:3, :3] @ rot_z(math.radians(roll_deg))  # about the optical axis (cv z)
    return T


def move_camera_to(world: GraspWorld, planner: GraspPlanner, executor: Executor, T_world_cv: np.ndarray,
                   rolls: tuple[float, ...]) -> bool:
    """Plan and follow a motion that puts the gripper camera at ``T_world_cv``, trying each
    roll (deg) about the optical axis in turn; whether one was reached."""
    for roll in rolls:
        traj = planner.plan_to_pose(tcp_pose_for_camera(world, rolled(T_world_cv, roll)), world.robot.get_qpos())
        if traj.ok:
            executor.follow(traj)
            executor.hold(0.1)  # let the arm come to rest before capturing
            return True
    return False


def explore(world: GraspWorld, planner: GraspPlanner, executor: Executor, target_id: int, cfg: ExploreConfig,
            rng_key: list[int]) -> tuple[ObservationFuser, dict[str, int]]:
    """Stage 1: observe the scene, moving the gripper camera around the target."""
    fuser = ObservationFuser(world, cfg, rng_key)
    voxel = planner.config.cloud_resolution
    stats = {"views_planned": 0, "views_failed": 0}
    t = world.spec.table
    planner.set_table(top_z=t.top_z, size=t.size, thickness=t.thickness)
    if cfg.use_shoulder:
        fuser.capture("shoulder")
    centre = fuser.target_centre(target_id)
    if centre is None:
        eye = np.asarray(cfg.survey_eye, dtype=np.float64)
        T = look_at_opencv(eye, eye - np.array([0.0, 0.0, 1.0]))
        executor.phase("survey")
        if move_camera_to(world, planner, executor, T, cfg.view_rolls_deg):
            fuser.capture("gripper")
        centre = fuser.target_centre(target_id)
        if centre is None:
            return fuser, stats
    executor.phase("explore")
    for T in view_poses(centre, world.robot.base_pose[:2, 3], cfg):
        p = fuser.obstacle_points(voxel)
        if len(p):
            planner.set_point_cloud(p, name=EXPLORE_CLOUD)
        if move_camera_to(world, planner, executor, T, cfg.view_rolls_deg):
            stats["views_planned"] += 1
            fuser.capture("gripper")
            centre = fuser.target_centre(target_id)
        else:
            stats["views_failed"] += 1
    planner.remove_point_cloud(EXPLORE_CLOUD)
    return fuser, stats


def observed_planning_scene(fuser: ObservationFuser, target_id: int, config: GraspConfig,
                            table, thin: float | None = None) -> PlanningScene | None:
    """Stage 2: the fused cloud as a planning scene (None if the target was never seen);
    ``thin`` (m): first keep one point per cube of this side (captures finer than that)."""
    p, lab, eyes = fuser.points()
    if thin is not None:
        keep = first_per_cell(p, thin)
        p, lab, eyes = p[keep], lab[keep], eyes[keep]
    if not np.any(lab == target_id):
        return None
    pts, nrm, labels = preprocess_cloud(p, config.antipodal, labels=lab, viewpoints=eyes)
    labels = np.asarray(labels, dtype=np.int64)
    geometry = TargetGeometry.voxels_of(pts[labels == target_id], config.antipodal.voxel_size)
    return PlanningScene(pts, nrm, labels, target_id, table, geometry)


@dataclass
class RenderedAttempt:
    """What an observation-based baseline's attempt starts from: its ``outcome`` (timings
    from ``t0``, ``perf_counter`` seconds), the rendered ``world``, a ``planner`` and an
    ``executor`` on it, and ``key`` (noise seed, scene crc32, target id), which seeds the
    attempt's depth noise and samplings."""

    outcome: GraspOutcome
    world: GraspWorld
    planner: GraspPlanner
    executor: Executor
    key: list[int]
    t0: float


def begin_rendered_attempt(spec: SceneSpec, db: ObjectDatabase, target_id: int, config: GraspConfig, method: str,
                           noise_seed: int, assets: PandaAssets | None = None) -> RenderedAttempt:
    """Build ``spec``'s rendered world for an attempt of ``method`` on ``target_id``
    (``ValueError`` naming the scene when it holds no such object); ``world_s`` timed."""
    t0 = time.perf_counter()
    obj = next((o for o in spec.objects if o.instance_id == target_id), None)
    if obj is None:
        raise ValueError(f"scene {spec.scene_id}: no object with instance id {target_id}")
    outcome = GraspOutcome(scene_id=spec.scene_id, target_id=target_id, category=obj.category, method=method)
    world = GraspWorld(spec, db, config.world, render=True, assets=assets)
    outcome.timings["world_s"] = time.perf_counter() - t0
    planner = GraspPlanner(world.robot.assets, config.planner, base_pose=world.robot.base_pose)
    key = [int(noise_seed), zlib.crc32(spec.scene_id.encode()), int(target_id)]
    return RenderedAttempt(outcome, world, planner, Executor(world), key, t0)


def run_antipodal(spec: SceneSpec, db: ObjectDatabase, target_id: int, config: GraspConfig,
                  assets: PandaAssets | None = None) -> AttemptResult:
    """The simple antipodal baseline on ``spec``'s object ``target_id`` (a rendered world)."""
    cfg = config.explore
    method = "antipodal-noisy" if cfg.noisy_depth else "antipodal"
    a = begin_rendered_attempt(spec, db, target_id, config, method, cfg.noise_seed, assets)
    t1 = time.perf_counter()
    fuser, stats = explore(a.world, a.planner, a.executor, target_id, cfg, a.key)
    a.outcome.extra["explore"] = {**stats, "observations": len(fuser.observations)}
    return grasp_observed(a, fuser, target_id, config, t1)


def grasp_observed(a: RenderedAttempt, fuser: ObservationFuser, target_id: int, config: GraspConfig,
                   t_explore: float) -> AttemptResult:
    """Stage 3 of an observation baseline: grasp ``target_id`` on the fused observations of
    attempt ``a`` (its exploration began at ``t_explore``, ``perf_counter`` seconds), or fail
    with ``no_candidate`` when no camera saw it."""
    outcome, world, executor = a.outcome, a.world, a.executor
    scene = observed_planning_scene(fuser, target_id, config, world.spec.table)
    outcome.timings["explore_s"] = time.perf_counter() - t_explore
    if scene is None:
        outcome.fail(NO_CANDIDATE, "the target was not seen by any camera")
        outcome.stage = "explore"
        outcome.sim_time_s = executor.steps * world.timestep
        outcome.wall_s = time.perf_counter() - a.t0
        return AttemptResult(outcome, executor.trajectory())
    outcome.extra["observed_points"] = int(len(scene.points))
    outcome.extra["observed_target_points"] = int(scene.target_mask.sum())
    sampler = AntipodalSampler(config.antipodal)
    result = grasp_in_world(world, scene, a.planner, sampler, config.execution, config.success, outcome, target_id,
                            executor=executor)
    outcome.wall_s = time.perf_counter() - a.t0
    return result
