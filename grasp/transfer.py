"""Twin methods: plan in a simulated twin, execute there, and transfer the joint trajectory.

* ``oracle``: the twin is the ground-truth scene itself. Plan and execute in the original
  world: the upper bound of planning in a twin.
* ``recon``: the twin is a reconstructed :class:`~data.scene_spec.SceneSpec`. Plan and
  execute in the twin world; if the grasp succeeds there, replay the very same recorded
  command sequence (:class:`grasp.joint_commands.JointTrajectory`) in a freshly loaded original
  world and judge it there (thesis 3.2.2). Both outcomes are recorded.

Grasp candidates come from "brute-force sampling" of the twin's models (thesis 3.2.2,
Figure 3.3): the scene cloud is every twin object's model surface samples
(:meth:`ObjectModel.surface_points`, placed by its pose and ``mesh_scale``) plus a grid on
the table top around them, voxelised to 5 mm with the normals of the meshes; the target's
points are labelled and seed the antipodal sampler; candidates are planned in cost order
until one plans (:func:`grasp.grasp_search.plan_grasp`). The planning cloud is built from the
twin world's state after settling, so the planner sees where the objects actually are.

Target correspondence (recon): the twin object for an original target is the twin object
with the same instance id, if it exists and its centre lies within
``TwinCloudConfig.match_distance`` (xy, metres) of the target's; otherwise the twin object
whose centre is nearest in xy, if within that distance; otherwise the attempt fails as
``not_in_twin``. Reconstructions that keep the original instance ids are thus matched by
id, others by position.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from data.scene_spec import SceneSpec
from grasp.antipodal import AntipodalConfig, AntipodalSampler, preprocess_cloud
from grasp.config import GraspConfig, TwinCloudConfig
from grasp.executor import AttemptResult, grasp_in_world, hold_and_measure
from grasp.joint_commands import JointTrajectory, replay
from grasp.planner import GraspPlanner
from grasp.planning_scene import PlanningScene, TargetGeometry, scaled_collision_obj
from grasp.success import NOT_IN_TWIN, GraspOutcome, measure_approach
from grasp.world import GraspWorld

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from grasp.panda_assets import PandaAssets


def object_surface(obj, model, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) world points and (n, 3) unit normals of placed object ``obj`` (its model ``model``)."""
    p, nrm = model.surface_points(n)
    s = np.asarray(obj.mesh_scale, dtype=np.float64)
    p = p * s
    nrm = nrm / s  # normals transform with the inverse transpose of the scaling
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    T = obj.pose
    return p @ T[:3, :3].T + T[:3, 3], nrm @ T[:3, :3].T


def table_grid(spec: SceneSpec, object_points: np.ndarray, spacing: float, margin: float) -> np.ndarray:
    """(M, 3) grid points on the table top under the objects' footprint grown by ``margin``."""
    t = spec.table
    hx, hy = t.size[0] / 2, t.size[1] / 2
    if len(object_points):
        lo = np.maximum(object_points[:, :2].min(0) - margin, [-hx, -hy])
        hi = np.minimum(object_points[:, :2].max(0) + margin, [hx, hy])
    else:
        lo, hi = np.array([-hx, -hy]), np.array([hx, hy])
    xs = np.arange(lo[0], hi[0] + 1e-9, spacing)
    ys = np.arange(lo[1], hi[1] + 1e-9, spacing)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, t.top_z)], axis=1)


def twin_planning_scene(spec: SceneSpec, db: ObjectDatabase, target_id: int, cloud_cfg: TwinCloudConfig,
                        antipodal_cfg: AntipodalConfig) -> PlanningScene:
    """The planner's cloud of a (twin) scene with ``target_id`` labelled (see the module docstring)."""
    ids = [o.instance_id for o in spec.objects]
    if target_id not in ids:
        raise ValueError(f"scene {spec.scene_id}: no object with instance id {target_id}; ids: {ids}")
    pts, nrms, labels = [], [], []
    geometry = None
    for o in spec.objects:
        model = db.get(o.category, o.model_id)
        p, n = object_surface(o, model, cloud_cfg.surface_points)
        pts.append(p)
        nrms.append(n)
        labels.append(np.full(len(p), o.instance_id, dtype=np.int64))
        if o.instance_id == target_id:
            geometry = TargetGeometry(o.pose, mesh_path=scaled_collision_obj(model, o.mesh_scale))
    obj_pts = np.concatenate(pts)
    table = table_grid(spec, obj_pts, cloud_cfg.table_spacing, cloud_cfg.table_margin)
    pts.append(table)
    nrms.append(np.tile([0.0, 0.0, 1.0], (len(table), 1)))
    labels.append(np.zeros(len(table), dtype=np.int64))
    p, n, lab = preprocess_cloud(np.concatenate(pts), antipodal_cfg, normals=np.concatenate(nrms),
                                 labels=np.concatenate(labels))
    assert geometry is not None and lab is not None
    return PlanningScene(p, n, np.asarray(lab, dtype=np.int64), target_id, spec.table, geometry)


def _new_outcome(spec: SceneSpec, target_id: int, method: str) -> GraspOutcome:
    obj = next((o for o in spec.objects if o.instance_id == target_id), None)
    if obj is None:
        raise ValueError(f"scene {spec.scene_id}: no object with instance id {target_id}; "
                         f"ids: {[o.instance_id for o in spec.objects]}")
    return GraspOutcome(scene_id=spec.scene_id, target_id=target_id, category=obj.category, method=method)


def plan_and_execute_in(spec: SceneSpec, db: ObjectDatabase, target_id: int, config: GraspConfig, method: str,
                        assets: PandaAssets | None = None) -> AttemptResult:
    """Build ``spec``'s world, plan on its settled state, execute and judge there."""
    t0 = time.perf_counter()
    outcome = _new_outcome(spec, target_id, method)
    world = GraspWorld(spec, db, config.world, assets=assets)
    outcome.timings["world_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    scene = twin_planning_scene(world.current_spec(), db, target_id, config.twin, config.antipodal)
    planner = GraspPlanner(world.robot.assets, config.planner, base_pose=world.robot.base_pose)
    sampler = AntipodalSampler(config.antipodal)
    outcome.timings["cloud_s"] = time.perf_counter() - t1
    result = grasp_in_world(world, scene, planner, sampler, config.execution, config.success, outcome, target_id,
                            target_pose_now=lambda: world.object_pose(target_id))
    outcome.wall_s = time.perf_counter() - t0
    return result


def run_oracle(spec: SceneSpec, db: ObjectDatabase, target_id: int, config: GraspConfig,
               assets: PandaAssets | None = None) -> AttemptResult:
    """Oracle twin: plan and execute in the ground-truth world of ``spec``."""
    return plan_and_execute_in(spec, db, target_id, config, "oracle", assets)


def match_target(original: SceneSpec, twin: SceneSpec, target_id: int,
                 max_distance: float) -> tuple[int | None, str, float]:
    """Twin instance id of ``original``'s object ``target_id``: (id or None, "instance_id" |
    "nearest_centre" | "none", xy distance m). See the module docstring."""
    target = next((o for o in original.objects if o.instance_id == target_id), None)
    if target is None:
        raise ValueError(f"scene {original.scene_id}: no object with instance id {target_id}")
    c = np.asarray(target.position[:2])
    dist = {o.instance_id: float(np.linalg.norm(np.asarray(o.position[:2]) - c)) for o in twin.objects}
    if target_id in dist and dist[target_id] <= max_distance:
        return target_id, "instance_id", dist[target_id]
    if not dist:
        return None, "none", float("inf")
    best = min(dist, key=lambda i: (dist[i], i))
    if dist[best] <= max_distance:
        return best, "nearest_centre", dist[best]
    return None, "none", dist[best]


def replay_in(spec: SceneSpec, db: ObjectDatabase, target_id: int, commands: JointTrajectory, config: GraspConfig,
              method: str, assets: PandaAssets | None = None) -> GraspOutcome:
    """Replay ``commands`` in a freshly loaded world of ``spec`` and judge the grasp of ``target_id``.

    The disturbance before closing is measured at the start of the recorded ``close`` phase.
    """
    t0 = time.perf_counter()
    outcome = _new_outcome(spec, target_id, method)
    world = GraspWorld(spec, db, config.world, assets=assets)
    outcome.stage = "replay"
    names = [n for n, _ in commands.phases]
    if "close" not in names or "hold" not in names:
        raise ValueError(f"joint trajectory has no close and hold phases to judge a grasp by (phases: {names})")
    close, hold = commands.phase_slice("close").start, commands.phase_slice("hold").start
    replay(world, commands, 0, close)
    approach = measure_approach(world, target_id)
    replay(world, commands, close, hold)
    cursor = [hold]

    def advance(n: int) -> None:
        replay(world, commands, cursor[0], cursor[0] + n)
        cursor[0] += n

    hold_s = (len(commands) - hold) * world.timestep
    outcome.judge(hold_and_measure(world, target_id, approach, hold_s, config.success, advance), config.success)
    outcome.sim_time_s = len(commands) * world.timestep
    outcome.wall_s = time.perf_counter() - t0
    return outcome


def run_recon(original: SceneSpec, twin: SceneSpec, db: ObjectDatabase, target_id: int, config: GraspConfig,
              twin_db: ObjectDatabase | None = None, assets: PandaAssets | None = None) -> AttemptResult:
    """Reconstructed twin: plan and execute in ``twin``; on success replay in ``original``.

    The returned outcome is the original world's (method ``recon``), with the twin's
    outcome in ``outcome.twin`` and the correspondence in ``outcome.extra``; the commands
    are the twin's. ``twin_db`` holds the twin's models (default ``db``).
    """
    t0 = time.perf_counter()
    outcome = _new_outcome(original, target_id, "recon")
    twin_id, how, dist = match_target(original, twin, target_id, config.twin.match_distance)
    outcome.extra["match"] = {"twin_id": twin_id, "by": how, "distance_m": dist}
    if twin_id is None:
        outcome.fail(NOT_IN_TWIN, f"no twin object within {config.twin.match_distance} m of the target "
                                  f"(nearest {dist:.3f} m)")
        outcome.stage = "match"
        outcome.wall_s = time.perf_counter() - t0
        empty = JointTrajectory(config.world.physics.timestep, np.zeros((0, 7)), np.zeros((0, 7)), np.zeros(0))
        return AttemptResult(outcome, empty)
    # Searched with the twin's margin (transfer.max_grasp_width); executed and replayed as configured.
    narrowed = config.for_reconstructed_twin()
    in_twin = plan_and_execute_in(twin, twin_db or db, twin_id, narrowed, "recon-twin", assets)
    if config.transfer.full_width_fallback and narrowed != config and not in_twin.outcome.success:
        # Nothing within the margin worked in the twin (none planned, or it failed there): the
        # twin, a fresh one, is searched again with the full opening rather than giving up.
        outcome.extra["full_width_after"] = in_twin.outcome.reason
        in_twin = plan_and_execute_in(twin, twin_db or db, twin_id, config, "recon-twin", assets)
    t_out = in_twin.outcome
    outcome.twin = t_out.to_dict()
    for key in ("n_candidates", "n_tried", "grasp_pose", "grasp_cost", "grasp_width"):
        setattr(outcome, key, getattr(t_out, key))
    outcome.timings = {f"twin_{k}": v for k, v in t_out.timings.items()}
    if not t_out.success:
        outcome.fail(t_out.reason or "crashed", f"in the twin: {t_out.message}")
        outcome.stage = f"twin-{t_out.stage}"
        outcome.sim_time_s = t_out.sim_time_s
    else:
        t1 = time.perf_counter()
        replayed = replay_in(original, db, target_id, in_twin.commands, config, "recon", assets)
        for key in ("success", "reason", "message", "stage", "measurement", "knocked_over", "sim_time_s"):
            setattr(outcome, key, getattr(replayed, key))
        outcome.timings["replay_s"] = time.perf_counter() - t1
    outcome.wall_s = time.perf_counter() - t0
    return AttemptResult(outcome, in_twin.commands)

