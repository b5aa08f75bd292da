"""The reconstruction pipeline: frames -> detections -> twin ``SceneSpec``.

``reconstruct_scene(frames, db, config)``:

1. **Detections** per frame: ground truth from the sidecars (``detector="oracle"``,
   optionally perturbed, :mod:`recon.oracle`) or a pose network (``detector="predictor"``:
   any object with ``predict(rgb, depth, intrinsics) -> list[Detection]``, such as
   ``posenet.predictor.Predictor``).
2. **Table plane**: RANSAC on the points outside the detections of all frames
   (:mod:`recon.support`); the twin's table top is the plane's height at the table centre.
3. With several views (``views="all"``), **fusion** of the detections into one per object
   in the world frame (:mod:`recon.fusion`).
4. **Matching**: ``method="ffb6d"``: CAD matching with 3-DoF rescaling at the detected pose
   (:mod:`recon.matching`), then each object set down on the plane (the thesis's
   pipeline); ``method="planes"``: the plane-based baseline (:mod:`recon.baselines.planes`).
5. **Fit to the observation** (``fit.enabled``, ``method="ffb6d"``): each object's table
   placement (x, y, yaw) and 3-DoF scale fitted to its observed points and to the free
   space of every view's depth, re-choosing among its best few models (:mod:`recon.fit`).
   Off by default.
6. **Cover the observation** (``cover.enabled``, ``method="ffb6d"``, on by default): each
   object grown and shifted (a mug also turned to its handle axis; one too tall for its
   model moved to a model of fitting proportions) until it holds the
   depth points above the table that are attributed to it (:mod:`recon.cover`).
7. **Refinement** (``refine=True``): upright, resting, penetration-free, verified in SAPIEN
   (:mod:`recon.refine`).

Between 2 and 4, for ``method="ffb6d"``, :mod:`recon.recover` adds the objects the detector
missed (points above the table that no detection explains, per view) and removes
duplicate detections (``recovery.enabled: false`` and ``recovery.dedupe: false`` give the
thesis's pipeline).

Detections that cannot be used (no points, a class without models, a bad pose) are
skipped with a logged reason, listed in ``ReconResult.skipped`` and in the twin's
provenance; they never produce a broken ``SceneSpec``.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from data.scene_spec import SceneSpec, TableSpec
from data.typed_config import from_dict, read_yaml
from recon.baselines.planes import PlanesConfig
from recon.cover import CoverConfig
from recon.fit import FitConfig
from recon.fusion import FusionConfig
from recon.matching import MatchingConfig, MatchingError, ModelMatcher, candidate_models
from recon.oracle import OracleConfig, PoseNoise
from recon.recover import RecoveryConfig
from recon.refine import RefineConfig, RefineReport
from recon.support import SupportConfig, TablePlane

if TYPE_CHECKING:
    from data.nocs_format import Frame
    from data.objects.database import ObjectDatabase
    from posenet.detection import Detection
    from recon.matching import Match

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReconConfig:
    """Everything the reconstruction reads; ``configs/recon/*.yaml`` map onto it.

    ``views``: ``"top-down"`` (view 0), ``"all"`` (every frame given) or a list of view
    ids; ``depth``: the depth the points come from (``clean`` render or SimKinect
    ``noisy``); ``model_set``: ``open`` (train-split models only) or ``closed`` (all
    models); ``min_score``: detections below are ignored; ``max_detections``: at most this
    many per view, the highest-scoring ones (a tabletop holds about ten objects; a poorly
    trained network can report dozens of overlapping boxes, and the refinement's pairwise
    work grows with their square); ``table``: size and thickness of
    the twin's table (its height is estimated).
    """

    method: Literal["ffb6d", "planes"] = "ffb6d"
    detector: Literal["oracle", "predictor"] = "oracle"
    model_set: Literal["open", "closed"] = "open"
    views: Any = "top-down"
    depth: Literal["clean", "noisy"] = "noisy"
    refine: bool = True
    min_score: float = 0.0
    max_detections: int = 32
    table: TableSpec = field(default_factory=TableSpec)
    matching: MatchingConfig = MatchingConfig()
    support: SupportConfig = SupportConfig()
    refinement: RefineConfig = RefineConfig()
    oracle: OracleConfig = OracleConfig()
    fusion: FusionConfig = FusionConfig()
    planes: PlanesConfig = PlanesConfig()
    recovery: RecoveryConfig = RecoveryConfig()
    fit: FitConfig = FitConfig()
    cover: CoverConfig = CoverConfig()

    def __post_init__(self) -> None:
        checks = {"method": ("ffb6d", "planes"), "detector": ("oracle", "predictor"), "model_set": ("open", "closed"),
                  "depth": ("clean", "noisy")}
        for name, allowed in checks.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"ReconConfig.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if not (isinstance(self.max_detections, int) and self.max_detections >= 1):
            raise ValueError(f"ReconConfig.max_detections must be an integer >= 1, got {self.max_detections!r}")
        v = self.views
        if not (v in ("top-down", "all") or (isinstance(v, (list, tuple)) and all(isinstance(i, int) for i in v))):
            raise ValueError(f"ReconConfig.views must be 'top-down', 'all' or a list of view ids, got {v!r}")

    @classmethod
    def from_yaml(cls, path: str | os.PathLike[str], **overrides: Any) -> ReconConfig:
        """Read a YAML config (unknown keys are errors naming the key and the file)."""
        raw = {**read_yaml(path, "recon config"), **overrides}
        return from_dict(cls, raw, str(path))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class ReconResult:
    """A reconstruction: the twin, the thesis-style twin before refinement, and how it came about."""

    spec: SceneSpec
    unrefined: SceneSpec
    detections: list[Detection]
    matches: list[Match]
    skipped: list[dict]
    plane: TablePlane
    refinement: RefineReport | None
    timings: dict[str, float] = field(default_factory=dict)


# --------------------------------------------------------------------------- frames


def scene_folders(root: str | os.PathLike[str]) -> list[Path]:
    """``root`` itself if it holds frames, else its sub-folders that do (sorted)."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"frames folder not found: {root}")
    if any(root.glob("*_meta.json")):
        return [root]
    found = sorted(p for p in root.rglob("*") if p.is_dir() and any(p.glob("*_meta.json")))
    if not found:
        raise ValueError(f"{root}: no frames (no *_meta.json) in it or below it")
    return found


def load_scene_frames(folder: str | os.PathLike[str], views: Any = "top-down") -> list[Frame]:
    """The frames of one scene folder: view 0 (``top-down``), ``all``, or the listed view ids."""
    from data.nocs_format import read_frame

    folder = Path(folder)
    ids = sorted(p.name[: -len("_meta.json")] for p in folder.glob("*_meta.json") if not p.name.startswith("."))
    if views == "top-down":
        want = [i for i in ids if i.isdigit() and int(i) == 0]
        if not want:
            raise ValueError(f"{folder}: no top-down view (frame 0000); available: {ids}")
    elif views == "all":
        want = ids
    else:
        want = [i for i in ids if i.isdigit() and int(i) in set(views)]
        missing = set(views) - {int(i) for i in want}
        if missing:
            raise ValueError(f"{folder}: views {sorted(missing)} not found; available: {ids}")
    if not want:
        raise ValueError(f"{folder}: no frames")
    return [read_frame(folder, i, load_coord=False) for i in want]


def load_ground_truth(folder: str | os.PathLike[str]) -> SceneSpec | None:
    """The folder's ``scene.json`` (the original scene) if present."""
    p = Path(folder) / "scene.json"
    return SceneSpec.load(p) if p.is_file() else None


# --------------------------------------------------------------------------- pipeline


def _frame_depth(frame: Frame, depth: str) -> np.ndarray:
    from recon.support import frame_depth

    return frame_depth(frame, depth)  # type: ignore[arg-type]


def detect(frame: Frame, cfg: ReconConfig, predictor: Any = None) -> list[Detection]:
    """The detections of one frame, camera frame (oracle or predictor)."""
    if cfg.detector == "oracle":
        from recon.oracle import oracle_detections

        return oracle_detections(frame, cfg.depth, cfg.oracle)
    if predictor is None:
        raise ValueError("ReconConfig.detector is 'predictor' but no predictor was given")
    dets = list(predictor.predict(frame.rgb, _frame_depth(frame, cfg.depth), frame.intrinsics))
    for d in dets:
        d.info.setdefault("frame_id", frame.frame_id)
        d.info.setdefault("source", "predictor")
    return dets


def _valid(det: Detection, min_score: float) -> str | None:
    """Why ``det`` must be skipped, or None."""
    if not np.isfinite(det.score) or det.score < min_score:
        return f"score {det.score} below min_score {min_score}"
    if not (np.isfinite(det.sRT).all() and np.isfinite(det.scales).all()):
        return "non-finite pose"
    return None


def _instance_ids(dets: list[Detection]) -> list[int]:
    """Twin instance ids: the detections' own where positive and unique (oracle detections
    carry the ground-truth ids, which the metrics then pair by), fresh ones otherwise."""
    ids = [int(d.instance_id) for d in dets]
    out, used = [], set()
    fresh = max([0, *ids]) + 1
    for i in ids:
        if i > 0 and i not in used:
            out.append(i)
        else:
            out.append(fresh)
            fresh += 1
        used.add(out[-1])
    return out


def reconstruct_scene(frames: list[Frame] | str | os.PathLike[str], db: ObjectDatabase,
                      config: ReconConfig = ReconConfig(), *, predictor: Any = None,
                      scene_id: str | None = None) -> ReconResult:
    """Reconstruct one scene (see the module docstring).

    ``frames`` a list of frames of one scene (each with its camera pose) or a scene folder
    (its views chosen by ``config.views``); ``predictor`` for ``detector="predictor"``.
    """
    from recon.fusion import fuse_detections
    from recon.refine import refine_scene
    from recon.support import background_points, fit_table_plane, rest_on_plane

    cfg = config
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if isinstance(frames, (str, os.PathLike)):
        frames = load_scene_frames(frames, cfg.views)
    if not frames:
        raise ValueError("reconstruct_scene: no frames")
    for f in frames:
        if f.camera_pose is None:
            raise ValueError(f"frame {f.frame_id}: no camera_pose (T_world_from_cv) in its sidecar")
    scene_id = scene_id or str(frames[0].info.get("scene_id", "scene"))

    t = time.perf_counter()
    per_view: list[tuple[list[Detection], np.ndarray]] = []
    skipped: list[dict] = []
    points_world = []
    for f in frames:
        dets = []
        found = list(detect(f, cfg, predictor))
        scores = np.array([d.score if np.isfinite(d.score) else -np.inf for d in found], dtype=float)
        # the detector's order is kept (twin instance ids follow it); only the excess goes
        best = set(np.argsort(-scores, kind="stable")[: cfg.max_detections].tolist())
        for k, d in enumerate(found):
            why = _valid(d, cfg.min_score)
            if why is None and k not in best:
                why = f"beyond the {cfg.max_detections} highest-scoring detections of the view (max_detections)"
            if why is None:
                dets.append(d)
            else:
                log.warning("%s/%s: skipping detection %d: %s", scene_id, f.frame_id, d.instance_id, why)
                skipped.append({"frame_id": f.frame_id, "instance_id": int(d.instance_id),
                                "class_id": int(d.class_id), "reason": why})
        exclude = np.zeros(f.depth.shape, dtype=bool)
        for d in dets:
            if d.mask.shape == exclude.shape:
                exclude |= d.mask
        if cfg.detector == "oracle":
            exclude |= f.mask > 0
        bg = background_points(f, cfg.depth, exclude)
        if len(bg) < 1000:  # masks covering (nearly) everything: let RANSAC sort the points out
            log.warning("%s/%s: only %d points outside the detections; fitting the table to all points",
                        scene_id, f.frame_id, len(bg))
            bg = background_points(f, cfg.depth)
        points_world.append(bg)
        per_view.append((dets, f.camera_pose))
    timings["detect"] = time.perf_counter() - t

    t = time.perf_counter()
    plane = fit_table_plane(np.concatenate(points_world), cfg.support)
    timings["table_plane"] = time.perf_counter() - t

    matcher = ModelMatcher(db, cfg.model_set, cfg.matching) if cfg.method == "ffb6d" else None
    if matcher is not None and cfg.recovery.enabled:
        from recon.recover import recover_detections

        t = time.perf_counter()
        next_id = 1 + max([0, *(int(d.instance_id) for dets, _ in per_view for d in dets)])
        for f, (dets, pose) in zip(frames, per_view, strict=True):
            # A detection the matcher will refuse explains nothing: its object may come back.
            usable = [d for d in dets if matcher.refusal(d) is None]
            found = recover_detections(_frame_depth(f, cfg.depth), f.intrinsics, pose, plane, usable, matcher,
                                       cfg.recovery, frame_id=f"{scene_id}/{f.frame_id}", first_instance_id=next_id)
            next_id += len(found)
            dets.extend(found)
        timings["recover"] = time.perf_counter() - t

    if len(per_view) > 1:
        t = time.perf_counter()
        detections = fuse_detections(per_view, cfg.fusion)
        T_world = np.eye(4)
        timings["fusion"] = time.perf_counter() - t
    else:
        detections, T_world = per_view[0][0], np.asarray(per_view[0][1], dtype=np.float64)
    if matcher is not None and cfg.recovery.dedupe:
        from recon.recover import remove_duplicates

        detections, removed = remove_duplicates(detections, T_world, cfg.recovery)
        for r in removed:
            log.warning("%s: skipping detection %d: %s", scene_id, r["instance_id"], r["reason"])
        skipped += removed
    ids = _instance_ids(detections)

    t = time.perf_counter()
    matches: list[Match] = []
    placed = []
    records = []
    extra: dict[str, Any] = {}
    if matcher is not None:
        for det, iid in zip(detections, ids, strict=True):
            try:
                m = matcher.match(det, T_world, instance_id=iid)
            except MatchingError as e:
                log.warning("%s: skipping %s", scene_id, e)
                skipped.append({"instance_id": int(det.instance_id), "class_id": int(det.class_id), "reason": str(e)})
                continue
            matches.append(m)
            placed.append(rest_on_plane(m.placed, m.model, plane, cfg.support.clearance_m))
            records.append(m.provenance())
    else:
        from recon.baselines.planes import reconstruct_planes

        res = reconstruct_planes(detections, T_world, plane, db, cfg.model_set, cfg.planes, instance_ids=ids)
        skipped += res.skipped
        placed = res.placed
        records = [{"instance_id": c.placed.instance_id, "model_id": c.model.model_id, "scale": c.scale,
                    "cost": c.cost, "coarse_cost": c.coarse_cost} for c in res.chosen]
        extra["planes"] = {"conflict_steps": res.conflict_steps, "penetration_mm": 1000.0 * res.penetration_m}
    timings["match"] = time.perf_counter() - t

    if matcher is not None and cfg.fit.enabled and placed:
        from recon.fit import DepthView, fit_scene

        t = time.perf_counter()
        # Free space from every view's depth (for fused detections, each view sees its part).
        views = [DepthView.build(_frame_depth(f, cfg.depth), f.intrinsics, f.camera_pose) for f in frames]
        fits = fit_scene(matches, placed, plane, views, db, T_world, cfg.fit, cfg.support.clearance_m)
        placed = [r.placed for r in fits]
        for rec, r in zip(records, fits, strict=True):
            rec["fit"] = r.record
            rec["model_id"] = r.placed.model_id
        timings["fit"] = time.perf_counter() - t

    if matcher is not None and cfg.cover.enabled and placed:
        from recon.cover import DepthObservation, cover_observations

        t = time.perf_counter()
        views = [DepthObservation(_frame_depth(f, cfg.depth), f.intrinsics, f.camera_pose) for f in frames]
        placed, covers = cover_observations(placed, views, plane, db, cfg.cover, cfg.support.clearance_m,
                                            candidates=lambda category: candidate_models(db, category, cfg.model_set))
        for rec, c, p in zip(records, covers, placed, strict=True):
            rec["cover"] = c
            rec["model_id"] = p.model_id
        timings["cover"] = time.perf_counter() - t

    table = dataclasses.replace(cfg.table, top_z=plane.top_z)
    noise = cfg.oracle.noise if cfg.detector == "oracle" else None
    provenance = {
        "generator": "recon.reconstruct_scene", "method": cfg.method, "detector": cfg.detector,
        "model_set": cfg.model_set, "depth": cfg.depth, "distance": cfg.matching.distance,
        "views": [f.frame_id for f in frames], "pose_noise": None if noise is None else dataclasses.asdict(noise),
        "table_plane": plane.to_json(), "objects": records, "skipped": skipped, **extra,
    }
    unrefined = SceneSpec(scene_id=scene_id, table=table, objects=placed, seed=None, object_db=db.id,
                          provenance=provenance)
    spec, report = unrefined, None
    if cfg.refine and placed:
        t = time.perf_counter()
        scores = {p.instance_id: float(d.score) for p, d in zip(placed, [m.detection for m in matches], strict=False)}
        spec, report = refine_scene(unrefined, db, cfg.refinement, scores if matches else None)
        timings["refine"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    spec.provenance["timings"] = dict(timings)
    return ReconResult(spec, unrefined, detections, matches, skipped, plane, report, timings)


__all__ = ["ReconConfig", "ReconResult", "reconstruct_scene", "load_scene_frames", "load_ground_truth",
           "scene_folders", "PoseNoise"]
