"""The Contact-GraspNet baseline (thesis 2.5.2): one view, pretrained CGN, plan, execute, judge.

Stages of :func:`run_cgn`:

1. **Observe**: the shoulder camera's RGB-D view (the first capture of the antipodal
   baseline, :class:`~grasp.baselines.antipodal_explore.ObservationFuser`): world points,
   robot pixels dropped, each labelled with its instance from the simulator's ground-truth
   segmentation; depth clean or SimKinect-noisy (``explore.noisy_depth``).
2. **Predict** (:class:`~grasp.baselines.cgn.predictor.CGNPredictor`): the target's local
   region of the full-scene cloud through the network, 2048 grasps with confidences.
3. **Select** (:func:`candidates_for`): the grasps whose contact point is a target point,
   most confident first, mapped to the TCP frame (:func:`~grasp.baselines.cgn.gripper.tcp_from_cgn`).
4. **Plan, execute, judge** (:func:`grasp.executor.grasp_in_world`) on the view's planning
   scene (5 mm voxels, as the antipodal baseline's): the first candidate that passes the
   execution checks and whose pre-grasp, approach and lift MPlib plans is executed and
   judged by :mod:`grasp.success`.

``outcome.extra["cgn"]`` records the counts (grasps on the target, above the threshold),
the region and the winning grasp's confidence; ``outcome.timings["inference_s"]`` and
``["inference_cpu_s"]`` the network's wall and CPU seconds.
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING

import numpy as np

from grasp.antipodal import AntipodalSampler, GraspCandidate
from grasp.baselines.antipodal_explore import (
    ObservationFuser,
    begin_rendered_attempt,
    observed_planning_scene,
)
from grasp.baselines.cgn.gripper import tcp_from_cgn
from grasp.config import CGNConfig, GraspConfig
from grasp.executor import AttemptResult, grasp_in_world
from grasp.success import NO_CANDIDATE

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from data.scene_spec import SceneSpec
    from grasp.baselines.cgn.predictor import Prediction
    from grasp.panda_assets import PandaAssets


def candidates_for(pred: Prediction, target_id: int, cfg: CGNConfig) -> list[GraspCandidate]:
    """The predicted grasps on ``target_id`` with confidence >= ``cfg.min_confidence``, most
    confident first, as TCP-frame candidates (``cost`` = -confidence, ``width`` the predicted
    width); with ``cfg.try_flipped`` each is followed by its finger-swapped twin."""
    keep = np.flatnonzero(pred.on(target_id) & (pred.confidence >= cfg.min_confidence))
    keep = keep[np.argsort(-pred.confidence[keep], kind="stable")]
    flips = (False, True) if cfg.try_flipped else (False,)
    return [GraspCandidate(tcp_from_cgn(pred.poses[k], cfg.gripper_depth_m, flip), float(pred.width[k]),
                           -float(pred.confidence[k]), 0)
            for k in keep for flip in flips]


def run_cgn(spec: SceneSpec, db: ObjectDatabase, target_id: int, config: GraspConfig,
            assets: PandaAssets | None = None, predictor=None) -> AttemptResult:
    """The Contact-GraspNet baseline on ``spec``'s object ``target_id`` (a rendered world).

    ``predictor``: a :class:`~grasp.baselines.cgn.predictor.CGNPredictor` to reuse (default:
    one on the installed checkpoint, loaded once per process).
    """
    from grasp.baselines.cgn.predictor import CGNPredictor

    cfg = config.cgn
    view_cfg = dataclasses.replace(config.explore, use_shoulder=True, n_views=0, thin_voxel=cfg.thin_voxel)
    method = "cgn-noisy" if view_cfg.noisy_depth else "cgn"
    predictor = predictor or CGNPredictor(cfg)  # loads the weights first: a missing wheel fails here
    a = begin_rendered_attempt(spec, db, target_id, config, method, view_cfg.noise_seed, assets)
    outcome, world, planner, executor, key, t0 = a.outcome, a.world, a.planner, a.executor, a.key, a.t0

    t1 = time.perf_counter()
    fuser = ObservationFuser(world, view_cfg, key)
    view = fuser.capture("shoulder")
    outcome.timings["observe_s"] = time.perf_counter() - t1
    n_target = int(np.sum(view.labels == target_id))
    outcome.extra["observed_points"] = int(len(view.points))
    outcome.extra["observed_target_points"] = n_target
    if n_target == 0:
        outcome.fail(NO_CANDIDATE, "the target is not visible in the shoulder camera's view")
        outcome.stage = "observe"
        outcome.wall_s = time.perf_counter() - t0
        return AttemptResult(outcome, executor.trajectory())

    t2 = time.perf_counter()
    T_cam = world.robot.cameras["shoulder"].pose
    pred = predictor.predict(view.points, view.labels, target_id, [int(cfg.seed), *key[1:]], T_cam)
    outcome.timings["inference_s"] = pred.inference_s
    outcome.timings["inference_cpu_s"] = pred.inference_cpu_s
    candidates = candidates_for(pred, target_id, cfg)
    on_target = pred.on(target_id)
    info = {"region_points": int(len(pred.region.index)), "region_size_m": float(pred.region.size),
            "n_on_target": int(on_target.sum()),
            "n_selected": len(candidates) // (2 if cfg.try_flipped else 1),
            "max_confidence_on_target": float(pred.confidence[on_target].max()) if on_target.any() else 0.0}
    outcome.extra["cgn"] = info
    # the planner's cloud as the antipodal baseline's: the view at its thinning, 5 mm voxels
    scene = observed_planning_scene(fuser, target_id, config, spec.table, thin=config.explore.thin_voxel)
    outcome.timings["cloud_s"] = time.perf_counter() - t2 - pred.inference_s
    if not candidates:
        outcome.fail(NO_CANDIDATE, f"no CGN grasp on the target with confidence >= {cfg.min_confidence} "
                                   f"({info['n_on_target']} contacts on it, best {info['max_confidence_on_target']:.3f})")
        outcome.stage = "sample"
        outcome.wall_s = time.perf_counter() - t0
        return AttemptResult(outcome, executor.trajectory())

    sampler = AntipodalSampler(config.antipodal)  # its gripper model serves the execution checks
    result = grasp_in_world(world, scene, planner, sampler, config.execution, config.success, outcome, target_id,
                            executor=executor, candidates=candidates)
    if outcome.grasp_cost is not None:
        info["confidence"] = -outcome.grasp_cost
    outcome.wall_s = time.perf_counter() - t0
    return result
