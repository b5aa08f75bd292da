"""One grasp attempt in a world (:func:`grasp_in_world`): search, execute, judge.

Its parts have their own modules: the planning scene and its candidate filters
(:mod:`grasp.planning_scene`), the candidate search (:mod:`grasp.grasp_search`) and the
recorded joint commands with their replay (:mod:`grasp.joint_commands`).

Pipeline of one attempt (thesis 2.3.2), given a
:class:`~grasp.planning_scene.PlanningScene` (a labelled cloud with normals, where the
target's points are known):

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

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from grasp.antipodal import AntipodalSampler, GraspCandidate
from grasp.config import ExecutionConfig, SuccessConfig
from grasp.grasp_search import GraspPlan, holding, plan_grasp
from grasp.joint_commands import Executor, JointTrajectory
from grasp.planner import GraspPlanner
from grasp.planning_scene import (
    TARGET_CLOUD,
    PlanningScene,
)
from grasp.success import (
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
