"""CAD model matching with 3-DoF rescaling (thesis 3.3.6).

For one detection, every model of its class is rescaled per canonical axis to the
detection's metric box extents (the 2-DoF aspect ratio plus the size), placed at the
detection's rigid pose, and scored by a Chamfer distance to the observed points; the
lowest score wins. The comparison runs in the detection's canonical frame (the observed
points are moved there once, instead of moving every model's samples).

Distances (metres, nearest-neighbour Euclidean, not squared, each term truncated at
``truncation_m`` so that a few stray depth pixels cannot dominate):

``one-way``
    mean over observed points of the distance to the nearest model sample (with
    ``point_to_plane``, to that sample's tangent plane: the model samples are a few
    millimetres apart, and the point-to-point distance to them has a floor of about half
    that spacing, larger than the shape differences between similar models): blind to the
    model's unseen back and bottom, which a single view cannot confirm.
``two-way``
    the mean of ``one-way`` and of its converse (model samples to the nearest observed
    point), the symmetric Chamfer distance; penalises model parts that were not seen.
``visible`` (the default)
    the mean of ``one-way`` and of the converse restricted to model samples whose normal
    faces the camera (back-face culling, no self-occlusion test): a middle ground. On the
    30 benchmark scenes it gave the twins closest to the originals (scene Chamfer distance
    0.07 mm below ``one-way``, about 3 standard errors, better in 20 of 30 scenes;
    ``two-way`` was no better than ``one-way``; ``benchmarks/results/recon.md``).

All models of a class are scored at once in torch, in chunks of ``chunk_models``, coarse
to fine (:class:`MatchingConfig`). The twin object keeps the detection's pose; its
``PlacedObject.extents_scale`` carries the per-axis rescaling (``scale`` its geometric
mean), so that its box equals the detected box.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np
import torch

from data.conventions import split_sRT
from data.scene_spec import PlacedObject

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from data.objects.model import ObjectModel
    from posenet.detection import Detection

log = logging.getLogger(__name__)

Distance = Literal["one-way", "two-way", "visible"]
ModelSet = Literal["open", "closed"]


class MatchingError(ValueError):
    """A detection that cannot be matched (no points, no models of its class, bad pose)."""


@dataclass(frozen=True)
class MatchingConfig:
    """How models are scored.

    ``model_points`` surface samples per model (a prefix of the model's cached,
    randomly ordered samples); ``observed_points`` observed points kept (a seeded random
    subset). With ``shortlist`` > 0 a coarse pass first scores every model with
    ``coarse_model_points`` / ``coarse_observed_points`` and only the ``shortlist`` best
    are rescored at full density (a cascade: the full-density score of 200 models would
    cost ten times as much). ``min_points``: fewer observed points than this and the
    detection is rejected; ``top_k`` best candidates are kept in the provenance;
    ``point_to_plane`` measures the observed-to-model term to the nearest sample's tangent
    plane; ``threads`` torch threads while scoring (None: torch's setting; the kernels take
    milliseconds, and on the shared 2-core benchmark machine one thread was 2-3x cheaper
    in CPU time than two); ``chunk_models`` models per batched matmul (2: the distance
    blocks stay in cache).
    """

    distance: Distance = "visible"
    model_points: int = 2048
    observed_points: int = 512
    shortlist: int = 16
    coarse_model_points: int = 512
    coarse_observed_points: int = 256
    truncation_m: float = 0.02
    chunk_models: int = 2
    min_points: int = 20
    top_k: int = 5
    point_to_plane: bool = True
    seed: int = 0
    threads: int | None = 1

    def __post_init__(self) -> None:
        if self.distance not in ("one-way", "two-way", "visible"):
            raise ValueError(f"MatchingConfig.distance must be one-way, two-way or visible, got {self.distance!r}")
        if min(self.model_points, self.observed_points, self.coarse_model_points, self.coarse_observed_points) < 16:
            raise ValueError(f"MatchingConfig: every point count must be >= 16, got {self}")
        if self.chunk_models < 1 or self.shortlist < 0:
            raise ValueError(f"MatchingConfig: chunk_models >= 1 and shortlist >= 0 needed, got {self}")
        if not self.truncation_m > 0:
            raise ValueError(f"MatchingConfig.truncation_m must be positive, got {self.truncation_m}")


@dataclass
class ModelBank:
    """Surface samples of the candidate models of one category, stacked for batching.

    ``points``/``normals`` (M, S, 3) float32 canonical frame, metres; ``extents`` (M, 3).
    """

    category: str
    models: list[ObjectModel]
    points: torch.Tensor
    normals: torch.Tensor
    extents: torch.Tensor

    @classmethod
    def build(cls, models: list[ObjectModel], n_points: int) -> ModelBank:
        if not models:
            raise ValueError("ModelBank needs at least one model")
        pts, nrm = [], []
        for m in models:
            p, n = m.surface_points()
            if len(p) < n_points:
                p, n = m.surface_points(n_points)
            pts.append(p[:n_points])
            nrm.append(n[:n_points])
        return cls(models[0].category, list(models), torch.from_numpy(np.stack(pts)).float(),
                   torch.from_numpy(np.stack(nrm)).float(),
                   torch.from_numpy(np.stack([m.extents for m in models])).float())

    def subset(self, index: np.ndarray | None = None, n_points: int | None = None) -> ModelBank:
        """The models ``index`` (all when None) with their first ``n_points`` samples."""
        k = self.points.shape[1] if n_points is None else min(n_points, self.points.shape[1])
        if index is None:  # views, no copies
            return ModelBank(self.category, list(self.models), self.points[:, :k], self.normals[:, :k], self.extents)
        idx = torch.as_tensor(np.asarray(index), dtype=torch.long)
        return ModelBank(self.category, [self.models[int(i)] for i in idx], self.points[idx, :k],
                         self.normals[idx, :k], self.extents[idx])


def candidate_models(db: ObjectDatabase, category: str, model_set: ModelSet) -> list[ObjectModel]:
    """Closed set: every model of the category; open set: its train-split models only."""
    if model_set not in ("open", "closed"):
        raise ValueError(f"model_set must be 'open' or 'closed', got {model_set!r}")
    return db.models(category, split="train" if model_set == "open" else None)


@dataclass
class Match:
    """The chosen model of one detection and its placement in the world frame.

    ``distance_m`` the chosen model's score; ``candidates`` the ``top_k`` (model_id,
    distance_m) pairs, best first; ``all_distances`` (M,) every candidate model's score in
    the bank's order (inf for models the coarse pass left off the shortlist); ``placed`` the twin object (``extents_scale`` carries the
    3-DoF rescaling, ``scale`` its geometric mean).
    """

    detection: Detection
    model: ObjectModel
    distance_m: float
    distance: str
    candidates: list[tuple[str, float]]
    placed: PlacedObject
    seconds: float
    all_distances: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    def provenance(self) -> dict:
        d = self.detection
        return {
            "instance_id": self.placed.instance_id,
            "model_id": self.model.model_id,
            "distance": self.distance,
            "distance_mm": 1000.0 * self.distance_m,
            "candidates": [{"model_id": m, "distance_mm": 1000.0 * v} for m, v in self.candidates],
            "detection": {"class_id": int(d.class_id), "score": float(d.score), "instance_id": int(d.instance_id),
                          "n_points": int(len(d.points)), "extents_m": d.extents.tolist(),
                          "sRT": d.sRT.tolist(), "scales": d.scales.tolist(),
                          **{k: v for k, v in d.info.items() if isinstance(v, (str, int, float, bool, dict, list))}},
        }


def check_detection(det: Detection, min_points: int) -> None:
    """``MatchingError`` naming the problem if ``det`` cannot be matched."""
    where = f"detection {det.instance_id} (class {det.class_id}, frame {det.info.get('frame_id', '?')})"
    if not (np.isfinite(det.sRT).all() and np.isfinite(det.scales).all()):
        raise MatchingError(f"{where}: non-finite pose")
    try:
        ext = det.extents
    except ValueError as e:
        raise MatchingError(f"{where}: {e}") from None
    if not (np.all(np.isfinite(ext)) and np.all(ext > 0)):
        raise MatchingError(f"{where}: extents must be positive, got {ext.tolist()}")
    pts = np.asarray(det.points)
    if len(pts) < min_points:
        raise MatchingError(f"{where}: {len(pts)} observed points (need at least {min_points})")
    if not np.isfinite(pts).all():
        raise MatchingError(f"{where}: non-finite observed points")


def _subsample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return points if len(points) <= n else points[rng.choice(len(points), n, replace=False)]


def chamfer_scores(observed: torch.Tensor, bank: ModelBank, target_extents: torch.Tensor, distance: Distance,
                   truncation: float, chunk: int, camera: torch.Tensor | None = None,
                   point_to_plane: bool = True) -> torch.Tensor:
    """(M,) scores of every model of ``bank`` rescaled to ``target_extents`` (3,).

    ``observed`` (n, 3) points in the detection's metric canonical frame; ``camera`` (k, 3)
    the centres of the cameras that saw them, in that frame (needed by ``visible``); ``point_to_plane`` measures
    the observed-to-model term to the nearest sample's tangent plane.
    """
    scores = []
    # Squared distances |o|^2 - 2 o.p + |p|^2 as one matmul of augmented coordinates
    # [o, |o|^2, 1] . [-2p, 1, |p|^2]: the (m, n, S) block is written once and read once.
    obs_aug = torch.cat([observed, (observed * observed).sum(dim=1, keepdim=True), torch.ones(len(observed), 1)], dim=1)
    for a in range(0, len(bank.models), chunk):
        factor = target_extents[None, :] / bank.extents[a:a + chunk]  # (m, 3)
        pts = bank.points[a:a + chunk] * factor[:, None, :]  # (m, S, 3)
        pts_aug = torch.cat([-2.0 * pts, torch.ones(*pts.shape[:2], 1), (pts * pts).sum(dim=2, keepdim=True)], dim=2)
        d = torch.matmul(obs_aug, pts_aug.transpose(1, 2))  # (m, n, S) squared distances
        # Normals of a per-axis scaled surface transform with the inverse scaling.
        nrm = torch.nn.functional.normalize(bank.normals[a:a + chunk] / factor[:, None, :], dim=2)
        near, idx = d.min(dim=2)  # (m, n)
        if point_to_plane:
            # Distance to the nearest sample's tangent plane: free of the sampling-density floor
            # (about half the sample spacing) that otherwise swamps shape differences.
            gi = idx[..., None].expand(-1, -1, 3)
            off = observed[None] - torch.gather(pts, 1, gi)
            near = (off * torch.gather(nrm, 1, gi)).sum(dim=2).abs()
        else:
            near = near.clamp_min(0.0).sqrt()
        fwd = near.clamp_max(truncation).mean(dim=1)
        if distance == "one-way":
            scores.append(fwd)
            continue
        bwd = d.amin(dim=1).clamp_min(0.0).sqrt().clamp_max(truncation)  # (m, S)
        if distance == "two-way":
            scores.append(0.5 * (fwd + bwd.mean(dim=1)))
            continue
        # Facing at least one of the cameras (k, 3) that observed the object.
        facing = (((camera[None, None, :, :] - pts[:, :, None, :]) * nrm[:, :, None, :]).sum(dim=3) > 0).any(dim=2)
        cnt = facing.sum(dim=1).clamp_min(1)
        scores.append(0.5 * (fwd + (bwd * facing).sum(dim=1) / cnt))
    return torch.cat(scores)


_BANKS: dict[tuple, ModelBank] = {}


def clear_model_cache() -> None:
    """Forget the stacked model samples shared by all matchers (e.g. to time a cold start)."""
    _BANKS.clear()


class ModelMatcher:
    """Matches detections against the models of an object database (banks cached per class)."""

    def __init__(self, db: ObjectDatabase, model_set: ModelSet = "open", cfg: MatchingConfig = MatchingConfig()):
        self.db, self.model_set, self.cfg = db, model_set, cfg
        self._banks: dict[str, ModelBank] = {}
        self._coarse: dict[str, ModelBank] = {}

    def bank(self, category: str) -> ModelBank:
        """The candidate models of ``category`` (shared by all matchers of this process)."""
        if category not in self._banks:
            models = candidate_models(self.db, category, self.model_set)
            if not models:
                raise MatchingError(f"object database {self.db.root} has no {self.model_set}-set {category} models")
            key = (str(self.db.root), category, tuple(m.model_id for m in models), self.cfg.model_points)
            if key not in _BANKS:
                _BANKS[key] = ModelBank.build(models, self.cfg.model_points)
            self._banks[category] = _BANKS[key]
        return self._banks[category]

    def refusal(self, det: Detection) -> str | None:
        """Why :meth:`match` would refuse ``det`` before scoring (too few or bad points, a bad
        pose, a class without tabletop models), or None."""
        try:
            check_detection(det, self.cfg.min_points)
            self._category(det)
        except MatchingError as e:
            return str(e)
        return None

    def _category(self, det: Detection) -> str:
        """``det``'s tabletop category; ``MatchingError`` for another class."""
        from data.conventions import TABLETOP_CATEGORIES, category_name

        try:
            category = category_name(det.class_id)
        except ValueError as e:
            raise MatchingError(f"detection {det.instance_id}: {e}") from None
        if category not in TABLETOP_CATEGORIES:
            raise MatchingError(f"detection {det.instance_id}: class {det.class_id} ({category}) is not a tabletop category")
        return category

    def match(self, det: Detection, T_world_from_cam: np.ndarray, instance_id: int | None = None) -> Match:
        """The best model for ``det`` and its world placement; ``MatchingError`` if impossible.

        ``T_world_from_cam`` (4, 4) places the detection's camera frame in the world;
        ``instance_id`` of the twin object (default: the detection's own, or 1).
        """
        t0 = time.perf_counter()
        cfg = self.cfg
        check_detection(det, cfg.min_points)
        category = self._category(det)
        try:
            bank = self.bank(category)
        except ValueError as e:
            raise MatchingError(f"detection {det.instance_id}: {e}") from None
        R, t, _ = split_sRT(det.sRT)
        ext = det.extents
        rng = np.random.default_rng([cfg.seed, int(det.instance_id), len(det.points)])
        obs = _subsample(np.asarray(det.points, dtype=np.float64), cfg.observed_points, rng)
        obs_canon = torch.from_numpy((obs - t) @ R).float()  # camera -> detection's metric canonical frame
        # Camera centres in the detection's frame: the origin for a single view; fused
        # detections list the world centres of the views they came from.
        cams = np.asarray(det.info.get("camera_centres", [[0.0, 0.0, 0.0]]), dtype=np.float64).reshape(-1, 3)
        cam_canon = torch.from_numpy((cams - t) @ R).float()
        target = torch.from_numpy(ext).float()

        def score(b: ModelBank, o: torch.Tensor) -> np.ndarray:
            return chamfer_scores(o, b, target, cfg.distance, cfg.truncation_m, cfg.chunk_models, cam_canon,
                                  cfg.point_to_plane).double().numpy()

        threads = torch.get_num_threads()
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        try:
            with torch.no_grad():
                if 0 < cfg.shortlist < len(bank.models):
                    coarse_obs = obs_canon[torch.from_numpy(rng.permutation(len(obs_canon))[:cfg.coarse_observed_points])]
                    if category not in self._coarse:
                        self._coarse[category] = bank.subset(None, cfg.coarse_model_points)
                    coarse = score(self._coarse[category], coarse_obs)
                    short = np.argsort(coarse, kind="stable")[: cfg.shortlist]
                    # Models off the shortlist are not rescored: their distance is left at inf.
                    scores = np.full(len(bank.models), np.inf)
                    scores[short] = score(bank.subset(short), obs_canon)
                else:
                    scores = score(bank, obs_canon)
        finally:
            torch.set_num_threads(threads)
        order = np.argsort(scores, kind="stable")
        best = bank.models[int(order[0])]
        ratio = ext / best.extents
        g = float(np.prod(ratio) ** (1.0 / 3.0))
        T = np.asarray(T_world_from_cam, dtype=np.float64) @ det.rigid_pose
        iid = instance_id if instance_id is not None else (int(det.instance_id) if det.instance_id > 0 else 1)
        placed = PlacedObject.from_pose(category, best.model_id, T, scale=g, extents_scale=tuple(ratio / g),
                                        instance_id=iid)
        cands = [(bank.models[int(k)].model_id, float(scores[k])) for k in order[: cfg.top_k]]
        if not math.isfinite(float(scores[order[0]])):
            raise MatchingError(f"detection {det.instance_id}: non-finite matching score")
        return Match(det, best, float(scores[order[0]]), cfg.distance, cands, placed, time.perf_counter() - t0, scores)


def match_detections(detections: list[Detection], db: ObjectDatabase, T_world_from_cam: np.ndarray,
                     model_set: ModelSet = "open", cfg: MatchingConfig = MatchingConfig()
                     ) -> tuple[list[Match], list[dict]]:
    """Match each detection; returns the matches and, for each skipped detection, a record
    ``{"instance_id", "class_id", "reason"}`` (also logged)."""
    matcher = ModelMatcher(db, model_set, cfg)
    matches, skipped = [], []
    for det in detections:
        try:
            matches.append(matcher.match(det, T_world_from_cam))
        except MatchingError as e:
            log.warning("skipping %s", e)
            skipped.append({"instance_id": int(det.instance_id), "class_id": int(det.class_id), "reason": str(e)})
    return matches, skipped
