"""Tabletop scene sampler (thesis 2.2.2 and 3.3.5).

Randomizations
--------------
* the number of objects, uniform in ``[min_objects, max_objects]`` (5..10);
* the models, drawn without repetition from the scene set's model pool (train split,
  test split, or all models), so categories appear in proportion to their model counts;
* each object's position, uniform inside the table-centre box ``region`` (metres), and its
  yaw, uniform in [0, 2 pi); every object stands upright (canonical y along world z) with
  its bottom on the table top.

Success conditions (a scene is accepted when)
---------------------------------------------
* no two objects interpenetrate at placement: the convex hulls of their footprints, grown
  by ``min_gap``, do not overlap (objects are upright and never stacked, so this 2D test of
  the 3D convex hulls is conservative);
* SAPIEN forward simulation of ``stability.duration_s`` (2 s) leaves every object tilted
  less than 18 degrees and moved less than 1 cm (:func:`data.sim.check_stability`).

Scene ``k`` of a set is sampled from ``default_rng([seed, set_code, k])``, so a scene does
not depend on any other: shards of a SLURM array sample only their own scenes.
"""

from __future__ import annotations

import logging
import math
import zlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np
from scipy.spatial import ConvexHull

from data.conventions import rot_z, upright_pose
from data.scene_spec import PlacedObject, SceneSpec, TableSpec
from data.sim import PhysicsConfig, StabilityConfig, check_stability

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from data.objects.model import ObjectModel

log = logging.getLogger(__name__)

ModelPool = Literal["train", "test", "all"]


@dataclass(frozen=True)
class SamplerConfig:
    """Scene sampler settings (metres, radians)."""

    min_objects: int = 5
    max_objects: int = 10
    region: tuple[float, float] = (0.45, 0.45)
    min_gap: float = 0.005
    placement_tries: int = 300
    scene_tries: int = 30
    drop_height: float = 0.0005
    stability: StabilityConfig = StabilityConfig()
    table: TableSpec = field(default_factory=TableSpec)

    def __post_init__(self) -> None:
        if not 1 <= self.min_objects <= self.max_objects:
            raise ValueError(f"SamplerConfig: need 1 <= min_objects <= max_objects, got {self.min_objects}, {self.max_objects}")
        if min(self.region) <= 0:
            raise ValueError(f"SamplerConfig: region must be positive, got {self.region}")


def set_code(name: str) -> int:
    """A stable integer for a scene-set name (used in the random seed sequence)."""
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def footprint(model: ObjectModel) -> np.ndarray:
    """(K, 2) convex hull, in the canonical (x, -z) plane, of the model's collision parts.

    For an upright object with yaw ``a`` the world footprint is ``Rz(a)[:2, :2] @ hull.T``.
    """
    pts = np.concatenate([m.vertices for m in model.collision_meshes()])
    xy = np.stack([pts[:, 0], -pts[:, 2]], axis=1)
    return xy[ConvexHull(xy).vertices]


def polygons_overlap(a: np.ndarray, b: np.ndarray, gap: float = 0.0) -> bool:
    """Separating-axis test of two convex polygons (K, 2), each grown by ``gap / 2``."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        pa, pb = a @ normals.T, b @ normals.T
        if np.any((pa.min(0) - pb.max(0) > gap) | (pb.min(0) - pa.max(0) > gap)):
            return False
    return True


class SceneSampler:
    """Samples stable tabletop scenes from an object database."""

    def __init__(self, db: ObjectDatabase, cfg: SamplerConfig = SamplerConfig(),
                 physics: PhysicsConfig = PhysicsConfig()) -> None:
        self.db, self.cfg, self.physics = db, cfg, physics
        self._footprints: dict[tuple[str, str], np.ndarray] = {}

    def pool(self, models: ModelPool) -> list[ObjectModel]:
        if models not in ("train", "test", "all"):
            raise ValueError(f"unknown model pool {models!r}; expected train, test or all")
        pool = self.db.models(split=None if models == "all" else models)
        if len(pool) < self.cfg.max_objects:
            raise ValueError(f"model pool {models!r} has {len(pool)} models, fewer than max_objects={self.cfg.max_objects}")
        return pool

    def _footprint(self, model: ObjectModel) -> np.ndarray:
        key = (model.category, model.model_id)
        if key not in self._footprints:
            self._footprints[key] = footprint(model)
        return self._footprints[key]

    def _place(self, models: list[ObjectModel], rng: np.random.Generator) -> list[PlacedObject] | None:
        cfg = self.cfg
        placed: list[PlacedObject] = []
        polys: list[np.ndarray] = []
        hx, hy = cfg.region[0] / 2, cfg.region[1] / 2
        for model in models:
            fp = self._footprint(model)
            for _ in range(cfg.placement_tries):
                yaw = float(rng.uniform(0, 2 * math.pi))
                poly = fp @ rot_z(yaw)[:2, :2].T
                lo, hi = poly.min(0), poly.max(0)
                # Keep the whole footprint inside the region.
                if np.any(hi - lo > [2 * hx, 2 * hy]):
                    break
                x = float(rng.uniform(-hx - lo[0], hx - hi[0]))
                y = float(rng.uniform(-hy - lo[1], hy - hi[1]))
                poly = poly + [x, y]
                if any(polygons_overlap(poly, q, cfg.min_gap) for q in polys):
                    continue
                z = cfg.table.top_z + float(model.extents[1]) / 2 + cfg.drop_height
                placed.append(PlacedObject.from_pose(model.category, model.model_id, upright_pose(x, y, z, yaw),
                                                     instance_id=len(placed) + 1))
                polys.append(poly)
                break
            else:
                return None
        return placed if len(placed) == len(models) else None

    def sample(self, scene_id: str, rng: np.random.Generator, models: ModelPool = "train") -> SceneSpec:
        """One accepted scene; ``RuntimeError`` naming the scene if none is found in
        ``scene_tries`` attempts."""
        pool = self.pool(models)
        cfg = self.cfg
        for attempt in range(cfg.scene_tries):
            n = int(rng.integers(cfg.min_objects, cfg.max_objects + 1))
            chosen = [pool[i] for i in rng.choice(len(pool), size=n, replace=False)]
            objects = self._place(chosen, rng)
            if objects is None:
                continue
            spec = SceneSpec(scene_id=scene_id, table=cfg.table, objects=objects, seed=int(rng.integers(2**31)),
                             object_db=self.db.id,
                             provenance={"generator": "data.scenes.SceneSampler", "attempt": attempt, "models": models})
            report = check_stability(spec, self.db, cfg.stability, self.physics)
            if report.stable:
                spec.provenance["stability"] = {"max_drift_m": report.max_drift_m,
                                                "max_tilt_deg": max(o.tilt_deg for o in report.objects)}
                return spec
            log.debug("scene %s attempt %d unstable: %s", scene_id, attempt, report.to_json())
        raise RuntimeError(f"scene {scene_id}: no stable placement found in {cfg.scene_tries} attempts")

    def sample_set(self, name: str, index: int, seed: int, models: ModelPool) -> SceneSpec:
        """Scene ``index`` of set ``name`` (e.g. "train", "test", "grasp"), deterministic."""
        rng = np.random.default_rng([seed, set_code(name), index])
        return self.sample(f"{name}_{index:05d}", rng, models)
