"""Candidate search (thesis 2.3.2): antipodal candidates on the planning scene's cloud, in
cost order, until one plans end to end: pre-grasp (IK + RRTConnect), the straight approach
(the target's own cloud ignored) and, with the target attached, the lift (:func:`plan_grasp`)."""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from grasp.antipodal import AntipodalSampler, GraspCandidate
from grasp.config import ExecutionConfig
from grasp.planner import STATUS_IK_FAILED, GraspPlanner, Trajectory
from grasp.planning_scene import (
    TARGET_CLOUD,
    PlanningScene,
    foreign_between,
    sweep_collides,
)
from grasp.robot import FINGER_MAX
from grasp.success import (
    IK_FAILED,
    NO_CANDIDATE,
    PLANNING_FAILED,
)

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
