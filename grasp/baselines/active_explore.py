"""The active-exploration baseline (thesis 2.4, after [KSP+15]): views chosen by trajectory
optimisation until an antipodal grasp is good enough, no twin.

Stages of an attempt:

1. **Observe**: capture with the shoulder camera and with the gripper camera at the home
   pose; every capture goes into the point fusion of the simple baseline
   (:class:`~grasp.baselines.antipodal_explore.ObservationFuser`) and into a TSDF map
   (:class:`~grasp.baselines.tsdf_map.TSDFMap`) centred on the target (found in the
   simulator's ground-truth segmentation, as in the thesis).
2. **Explore**, up to ``active.max_rounds`` rounds, each: stop if the sampler's best grasp
   of the target on the fused cloud costs at most ``active.grasp_cost_threshold``;
   otherwise detect the frontiers and the occluded regions near the target from the
   gripper camera's position (:mod:`grasp.baselines.frontiers`), optimise the next
   ``horizon`` joint-velocity steps (:mod:`grasp.baselines.view_optimizer`, started from a
   joint-space line towards a view of the regions from beyond their occluders) and
   execute them one step at a time, capturing after each. Beyond the thesis, every step
   is planned with MPlib against the table and everything observed so far, so an
   exploration move that would collide is not made (the thesis's optimiser checked no
   collisions); the round then ends early. The whole horizon is executed before the
   frontiers are detected again (not only its first step, as a receding horizon would):
   a detection and optimisation takes seconds (7.6 s per attempt that moved, on the 50
   grasp scenes), several captures' worth.
3. **Grasp** as the simple baseline does (:func:`grasp.executor.grasp_in_world`), after
   moving back to the home pose when the arm explored (``active.return_home``; beyond the
   thesis, whose most frequent failure was grasp planning from the near-singular poses
   exploration ended in): the antipodal sampler on the fused cloud (not on the TSDF's
   surface, which doubles thin walls seen from both sides: thesis Figure 2.10), plan,
   approach, close, lift, hold.

Everything the robot is commanded is in the attempt's
:class:`~grasp.joint_commands.JointTrajectory`; ``outcome.extra["active"]`` records the
rounds, the steps made and refused, the stop reason, the uncertainty (summed covariance
traces, m^2) the optimiser expected before and after each horizon and its seconds.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from data.conventions import look_at_opencv
from grasp.antipodal import AntipodalSampler
from grasp.baselines.antipodal_explore import (
    EXPLORE_CLOUD,
    ObservationFuser,
    begin_rendered_attempt,
    grasp_observed,
    move_camera_to,
    observed_planning_scene,
    rolled,
    tcp_pose_for_camera,
)
from grasp.baselines.frontiers import Frontiers, detect_frontiers
from grasp.baselines.tsdf_map import TSDFMap
from grasp.baselines.view_optimizer import (
    HEURISTIC_AZIMUTHS_DEG,
    Pinhole,
    ViewTrajectoryProblem,
    initial_controls,
    look_from_beyond,
)
from grasp.config import GraspConfig
from grasp.executor import AttemptResult
from grasp.grasp_search import sample_candidates

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from data.scene_spec import SceneSpec
    from grasp.joint_commands import Executor
    from grasp.panda_assets import PandaAssets
    from grasp.planner import GraspPlanner
    from grasp.world import GraspWorld


def camera_pose_of_tcp(world: GraspWorld, T_world_tcp: np.ndarray) -> np.ndarray:
    """The gripper camera's ``T_world_cv`` when the TCP is at ``T_world_tcp`` (inverse of
    :func:`~grasp.baselines.antipodal_explore.tcp_pose_for_camera`)."""
    cfg = world.robot.config
    T_hand_cv = np.asarray(cfg.gripper_camera_pose, dtype=np.float64)
    T_hand_tcp = np.eye(4)
    T_hand_tcp[2, 3] = cfg.tcp_offset
    return T_world_tcp @ np.linalg.inv(T_hand_tcp) @ T_hand_cv


class ActiveExploration:
    """One attempt's exploration of ``world`` for ``target_id`` (stage 1 and 2 above)."""

    def __init__(self, world: GraspWorld, planner: GraspPlanner, executor: Executor, target_id: int,
                 config: GraspConfig, rng_key: list[int]):
        self.world, self.planner, self.executor = world, planner, executor
        self.target_id, self.config = target_id, config
        self.fuser = ObservationFuser(world, config.explore, rng_key)
        self.map: TSDFMap | None = None
        self._pending: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        cam = world.robot.cameras["gripper"]
        c = cam.config
        self.camera = Pinhole(cam.K, c.width, c.height, max(c.near, config.active.min_camera_range),
                              min(c.far, config.explore.max_depth))
        self.stats: dict[str, Any] = {"rounds": 0, "steps": 0, "steps_refused": 0, "captures": 0,
                                      "stop": "", "optimise_s": 0.0, "rounds_detail": []}

    # ------------------------------------------------------------------ observing

    def _sink(self, depth: np.ndarray, K: np.ndarray, T: np.ndarray) -> None:
        if self.map is None:
            self._pending.append((depth, K, T))
        else:
            self.map.integrate(depth, K, T, self.config.explore.max_depth)

    def capture(self, camera: str) -> None:
        self.fuser.capture(camera, self._sink)
        self.stats["captures"] += 1

    def _start_map(self, centre: np.ndarray) -> None:
        a = self.config.active
        top = self.world.spec.table.top_z
        voxel = a.map_length / a.map_resolution
        origin = np.array([centre[0] - a.map_length / 2, centre[1] - a.map_length / 2, top - 2 * voxel])
        self.map = TSDFMap(origin, a.map_length, a.map_resolution, a.sdf_trunc)
        for depth, K, T in self._pending:
            self.map.integrate(depth, K, T, self.config.explore.max_depth)
        self._pending.clear()

    # ------------------------------------------------------------------ the robot

    def arm_qpos(self) -> np.ndarray:
        return self.world.robot.get_qpos()[:7].copy()

    def camera_pose(self, arm_q: np.ndarray) -> np.ndarray:
        """``T_world_cv`` of the gripper camera at arm joints ``arm_q`` (7,)."""
        q = self.world.robot.get_qpos().copy()
        q[:7] = arm_q
        return camera_pose_of_tcp(self.world, self.planner.fk(q))

    def _update_obstacles(self) -> None:
        p = self.fuser.obstacle_points(self.planner.config.cloud_resolution)
        if len(p):
            self.planner.set_point_cloud(p, name=EXPLORE_CLOUD)

    def _reach(self, eye: np.ndarray, centre: np.ndarray) -> np.ndarray | None:
        """Arm joints (7,) that put the gripper camera at ``eye`` looking at ``centre``, if IK finds them."""
        T = look_at_opencv(eye, centre)
        q = self.world.robot.get_qpos()
        for roll in self.config.explore.view_rolls_deg:
            _, sol = self.planner.ik(tcp_pose_for_camera(self.world, rolled(T, roll)), q)
            if sol is not None:
                return np.asarray(sol)[:7]
        return None

    def heuristic_goal(self, problem: ViewTrajectoryProblem, frontiers: Frontiers) -> np.ndarray | None:
        """The optimiser's starting goal: of the reachable views from beyond the occluders
        (:data:`HEURISTIC_AZIMUTHS_DEG`), the one whose single view leaves the least uncertainty."""
        ex = self.config.explore
        best, best_u = None, problem.view_uncertainty(problem.q0)
        for azimuth in HEURISTIC_AZIMUTHS_DEG:
            eye, centre = look_from_beyond(frontiers.regions, frontiers.boxes, ex.view_distance,
                                           ex.view_elevation_deg, azimuth)
            goal = self._reach(eye, centre)
            if goal is None:
                continue
            u = problem.view_uncertainty(goal)
            if u < best_u - 1e-9:
                best, best_u = goal, u
            if best_u < 0.05 * len(frontiers.regions):  # nearly everything seen: good enough
                break
        return best

    # ------------------------------------------------------------------ the loop

    def good_grasp_found(self) -> tuple[bool, float | None]:
        """Whether the sampler's best target grasp on the fused cloud is under the threshold; its cost."""
        scene = observed_planning_scene(self.fuser, self.target_id, self.config, self.world.spec.table)
        if scene is None:
            return False, None
        candidates, _ = sample_candidates(AntipodalSampler(self.config.antipodal), scene, self.config.execution)
        if not candidates:
            return False, None
        best = float(candidates[0].cost)
        return best <= self.config.active.grasp_cost_threshold, best

    def explore_round(self) -> str:
        """One round; returns why exploration should stop ("" to go on)."""
        a = self.config.active
        detail: dict[str, Any] = {}
        self.stats["rounds_detail"].append(detail)
        good, best = self.good_grasp_found()
        detail["best_cost"] = best
        if good:
            return "grasp"
        centre = self.fuser.target_centre(self.target_id)
        q0 = self.arm_qpos()
        eye = self.camera_pose(q0)[:3, 3]
        frontiers = detect_frontiers(self.map.grid(), eye, self.world.spec.table.top_z, centre, a.frontier)
        detail["boxes"], detail["regions"] = len(frontiers.boxes), len(frontiers.regions)
        if not frontiers.regions:
            return "no occluded region"
        t0 = time.perf_counter()
        self._update_obstacles()  # the heuristic's IK avoids what has been observed
        problem = ViewTrajectoryProblem(q0, frontiers.regions, frontiers.boxes, self.camera, self.camera_pose,
                                        self.planner.arm_joint_limits(), a.optimizer)
        goal = self.heuristic_goal(problem, frontiers)
        detail["heuristic_goal"] = goal is not None
        u = problem.solve(initial_controls(q0, goal, a.optimizer))
        dt = time.perf_counter() - t0
        self.stats["optimise_s"] += dt
        detail.update(prior=problem.prior_uncertainty(), expected=problem.uncertainty(u),
                      evaluations=problem.evaluations, optimise_s=dt)
        states = problem.states(u)
        if np.abs(states - q0).max() < a.min_motion_rad:
            return "no motion"
        detail["steps"] = 0
        for x in states:
            self._update_obstacles()
            q = self.world.robot.get_qpos().copy()
            goal_q = q.copy()
            goal_q[:7] = x
            traj = self.planner.plan_to_qpos(goal_q, q)
            if not traj.ok:
                self.stats["steps_refused"] += 1
                detail["refused"] = traj.message
                break
            self.executor.follow(traj)
            self.executor.hold(0.1)  # let the arm come to rest before capturing
            self.capture("gripper")
            self.stats["steps"] += 1
            detail["steps"] += 1
        return ""

    def run(self) -> ObservationFuser:
        """Observe, then explore until a stop reason; the fused observations."""
        ex, a = self.config.explore, self.config.active
        t = self.world.spec.table
        self.planner.set_table(top_z=t.top_z, size=t.size, thickness=t.thickness)
        if ex.use_shoulder:
            self.capture("shoulder")
        self.capture("gripper")
        centre = self.fuser.target_centre(self.target_id)
        if centre is None:
            eye = np.asarray(ex.survey_eye, dtype=np.float64)
            self.executor.phase("survey")
            if move_camera_to(self.world, self.planner, self.executor,
                               look_at_opencv(eye, eye - np.array([0.0, 0.0, 1.0])), ex.view_rolls_deg):
                self.capture("gripper")
            centre = self.fuser.target_centre(self.target_id)
            if centre is None:
                self.stats["stop"] = "target not seen"
                return self.fuser
        self._start_map(centre)
        self.executor.phase("explore")
        stop = "rounds"
        for _ in range(a.max_rounds):
            self.stats["rounds"] += 1
            reason = self.explore_round()
            if reason:
                stop = reason
                break
        self.stats["stop"] = stop
        if self.stats["steps"] and a.return_home:
            self._return_home()
        self.planner.remove_point_cloud(EXPLORE_CLOUD)
        return self.fuser

    def _return_home(self) -> None:
        """Move back to the home pose (planned against what was observed) before grasping."""
        self._update_obstacles()
        home = np.asarray(self.world.config.robot.rest_qpos, dtype=np.float64)
        q = self.world.robot.get_qpos()
        goal = q.copy()
        goal[:7] = home[:7]
        traj = self.planner.plan_to_qpos(goal, q)
        self.stats["returned_home"] = bool(traj.ok)
        if traj.ok:
            self.executor.phase("return")
            self.executor.follow(traj)
            self.executor.hold(0.1)


def run_explore(spec: SceneSpec, db: ObjectDatabase, target_id: int, config: GraspConfig,
                assets: PandaAssets | None = None) -> AttemptResult:
    """The active-exploration baseline on ``spec``'s object ``target_id`` (a rendered world)."""
    method = "explore-noisy" if config.explore.noisy_depth else "explore"
    a = begin_rendered_attempt(spec, db, target_id, config, method, config.explore.noise_seed, assets)
    t1 = time.perf_counter()
    exploration = ActiveExploration(a.world, a.planner, a.executor, target_id, config, a.key)
    fuser = exploration.run()
    a.outcome.extra["active"] = exploration.stats
    return grasp_observed(a, fuser, target_id, config, t1)
