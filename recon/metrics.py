"""How close a twin is to the original scene, and whether it stands (thesis 3.3.1).

Chamfer distance (CD), everywhere in this package: for point sets ``A`` and ``B``,
``CD = (mean_a min_b |a - b| + mean_b min_a |a - b|) / 2``, Euclidean distances **not
squared**, in **metres** in the API; reports print millimetres (``*_mm`` fields).

Surfaces are sampled at a uniform density (``points_per_m2``, about 4 per cm^2) over the
visual meshes of all table-top objects (the table itself is left out: it would only
dilute the measure). Each object's samples are a prefix of its model's fixed, randomly
ordered surface samples, scaled and posed: an object reconstructed with the right model
at the right pose therefore has a CD of exactly zero, not the sampling noise of two
independent draws.

Stability: forward-simulate ``duration_s`` = 2 s in SAPIEN (:func:`data.sim.check_stability`);
an object has fallen when it tilts ``tilt_limit_deg`` = 18 deg or more from upright; a
scene is unstable when any object falls. Drift (centre moved more than 1 cm) is reported
beside it but does not make a scene unstable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from data.sim import StabilityConfig, check_stability

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from data.objects.model import ObjectModel
    from data.scene_spec import PlacedObject, SceneSpec

_AREA: dict[str, float] = {}


@dataclass(frozen=True)
class ChamferConfig:
    """Surface sampling density (points per square metre) and per-object bounds."""

    points_per_m2: float = 40000.0
    min_points: int = 128
    max_points: int = 4096

    def __post_init__(self) -> None:
        if not (self.points_per_m2 > 0 and 1 <= self.min_points <= self.max_points):
            raise ValueError(f"ChamferConfig: need points_per_m2 > 0 and 1 <= min_points <= max_points, got {self}")


@dataclass(frozen=True)
class Chamfer:
    """Directed mean nearest-neighbour distances (metres) between two point sets."""

    a_to_b: float
    b_to_a: float

    @property
    def value(self) -> float:
        """The Chamfer distance: mean of the two directions, metres."""
        return 0.5 * (self.a_to_b + self.b_to_a)

    @property
    def mm(self) -> float:
        return 1000.0 * self.value

    def to_json(self) -> dict:
        """Millimetres; None where a set was empty (JSON has no infinity)."""
        def mm(v: float) -> float | None:
            return 1000.0 * v if math.isfinite(v) else None

        return {"chamfer_mm": mm(self.value), "a_to_b_mm": mm(self.a_to_b), "b_to_a_mm": mm(self.b_to_a)}


def chamfer(a: np.ndarray, b: np.ndarray) -> Chamfer:
    """Chamfer distance between point sets (n, 3) and (m, 3), metres; inf if either is empty."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    if len(a) == 0 or len(b) == 0:
        return Chamfer(math.inf, math.inf)
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("chamfer: non-finite points")
    ab = cKDTree(b).query(a, workers=1)[0]
    ba = cKDTree(a).query(b, workers=1)[0]
    return Chamfer(float(ab.mean()), float(ba.mean()))


def _surface_area(model: ObjectModel) -> float:
    key = str(model.path)
    if key not in _AREA:
        _AREA[key] = float(model.visual_mesh().area)
    return _AREA[key]


def object_surface_points(obj: PlacedObject, model: ObjectModel, cfg: ChamferConfig = ChamferConfig()) -> np.ndarray:
    """(n, 3) world points on the visual surface of a placed object (see the module docstring)."""
    s = obj.mesh_scale
    # Area of a per-axis scaled surface, to first order: the mean of the pairwise factor products.
    area = _surface_area(model) * float((s[0] * s[1] + s[1] * s[2] + s[0] * s[2]) / 3.0)
    n = int(np.clip(round(cfg.points_per_m2 * area), cfg.min_points, cfg.max_points))
    # Always the same base sample set, so that equal objects get equal prefixes.
    pts, _ = model.surface_points(max(cfg.max_points, 4096))
    T = obj.pose
    return (pts[:n] * s) @ T[:3, :3].T + T[:3, 3]


def scene_surface_points(spec: SceneSpec, db: ObjectDatabase, cfg: ChamferConfig = ChamferConfig()
                         ) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) surface points of all objects of ``spec`` and (N,) their instance ids."""
    pts, ids = [], []
    for o in spec.objects:
        p = object_surface_points(o, db.get(o.category, o.model_id), cfg)
        pts.append(p)
        ids.append(np.full(len(p), o.instance_id))
    if not pts:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    return np.concatenate(pts), np.concatenate(ids)


def scene_chamfer(original: SceneSpec, twin: SceneSpec, db: ObjectDatabase, twin_db: ObjectDatabase | None = None,
                  cfg: ChamferConfig = ChamferConfig()) -> Chamfer:
    """Scene-level Chamfer distance between all objects of ``original`` and ``twin`` (metres)."""
    a, _ = scene_surface_points(original, db, cfg)
    b, _ = scene_surface_points(twin, twin_db or db, cfg)
    return chamfer(a, b)


def pair_objects(original: SceneSpec, twin: SceneSpec, by: Literal["auto", "instance", "centre"] = "auto",
                 max_centre_distance_m: float = 0.1) -> list[tuple[int, int]]:
    """(original instance id, twin instance id) pairs of corresponding objects.

    ``instance``: equal instance ids (oracle reconstructions keep the ground-truth ids);
    ``centre``: a minimum-cost assignment on centre distances, pairs farther apart than
    ``max_centre_distance_m`` dropped; ``auto``: ``instance`` when the twin says its
    detections came from the oracle, else ``centre``.
    """
    if by == "auto":
        by = "instance" if twin.provenance.get("detector") == "oracle" else "centre"
    if by == "instance":
        twin_ids = {o.instance_id for o in twin.objects}
        return [(o.instance_id, o.instance_id) for o in original.objects if o.instance_id in twin_ids]
    if by != "centre":
        raise ValueError(f"pair_objects: by must be auto, instance or centre, got {by!r}")
    if not original.objects or not twin.objects:
        return []
    A = np.array([o.position for o in original.objects])
    B = np.array([o.position for o in twin.objects])
    cost = np.linalg.norm(A[:, None, :] - B[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(cost)
    return [(original.objects[r].instance_id, twin.objects[c].instance_id)
            for r, c in zip(rows, cols, strict=True) if cost[r, c] <= max_centre_distance_m]


def per_object_chamfer(original: SceneSpec, twin: SceneSpec, db: ObjectDatabase, twin_db: ObjectDatabase | None = None,
                       by: Literal["auto", "instance", "centre"] = "auto", cfg: ChamferConfig = ChamferConfig()
                       ) -> list[dict]:
    """Chamfer distance of each twin object to its original counterpart.

    One record per original object: ``{"instance_id", "twin_instance_id", "category",
    "model_id", "twin_model_id", "chamfer_mm"}``; unpaired originals get ``None`` twin
    fields and ``chamfer_mm = None``.
    """
    twin_db = twin_db or db
    pairs = dict(pair_objects(original, twin, by))
    twin_by_id = {o.instance_id: o for o in twin.objects}
    out = []
    for o in original.objects:
        rec = {"instance_id": o.instance_id, "category": o.category, "model_id": o.model_id}
        t = twin_by_id.get(pairs.get(o.instance_id, -1))
        if t is None:
            out.append({**rec, "twin_instance_id": None, "twin_model_id": None, "chamfer_mm": None})
            continue
        c = chamfer(object_surface_points(o, db.get(o.category, o.model_id), cfg),
                    object_surface_points(t, twin_db.get(t.category, t.model_id), cfg))
        out.append({**rec, "twin_instance_id": t.instance_id, "twin_model_id": t.model_id,
                    "twin_category": t.category, "chamfer_mm": c.mm})
    return out


def placement_errors(original: SceneSpec, twin: SceneSpec, db: ObjectDatabase, twin_db: ObjectDatabase | None = None,
                     by: Literal["auto", "instance", "centre"] = "auto") -> list[dict]:
    """How each paired twin object's box sits against its original's (world frame).

    One record per paired object: ``{"instance_id", "category", "centre_error_mm"`` (table
    plane, xy), ``"width_ratio"`` (largest horizontal extent of the twin's box over the
    original's), ``"height_ratio"``, ``"handle_yaw_error_deg"`` (mugs paired with mugs: the
    angle between the canonical x axes, the handle's, projected on the table; else None)}.
    """
    twin_db = twin_db or db
    twin_by_id = {o.instance_id: o for o in twin.objects}
    orig_by_id = {o.instance_id: o for o in original.objects}

    def extents(o, d) -> np.ndarray:  # world axis-aligned extents of the object's box
        R = np.asarray(o.pose)[:3, :3]
        return np.abs(R) @ (d.get(o.category, o.model_id).extents * np.asarray(o.mesh_scale))

    out = []
    for oid, tid in pair_objects(original, twin, by):
        o, t = orig_by_id[oid], twin_by_id[tid]
        eo, et = extents(o, db), extents(t, twin_db)
        yaw = None
        if o.category == t.category == "mug":
            a, b = np.asarray(o.pose)[:2, 0], np.asarray(t.pose)[:2, 0]
            yaw = abs(math.degrees(math.atan2(a[0] * b[1] - a[1] * b[0], float(a @ b))))
        out.append({"instance_id": oid, "category": o.category,
                    "centre_error_mm": 1000 * float(np.linalg.norm(np.subtract(t.position[:2], o.position[:2]))),
                    "width_ratio": float(et[:2].max() / eo[:2].max()), "height_ratio": float(et[2] / eo[2]),
                    "handle_yaw_error_deg": yaw})
    return out


def crowding(spec: SceneSpec, db: ObjectDatabase, gap_m: float = 0.004) -> dict:
    """How tightly ``spec``'s objects stand: ``{"objects", "close_objects"}``, the number
    of objects whose collision hulls (the ones SAPIEN simulates) come within ``gap_m`` of a
    neighbour's. The scene sampler leaves at least 5 mm between footprints, so a true scene
    has none closer than that; in a twin such pairs make the grasp planner's lift check (a
    2 mm octree of the neighbours) see the held object touch its neighbour."""
    from recon.collision import overlapping_pairs, pose_hulls

    hulls = [pose_hulls(db.get(o.category, o.model_id), o) for o in spec.objects]
    close = {k for _, i, j in overlapping_pairs(hulls, gap_m) for k in (i, j)}
    return {"objects": len(hulls), "close_objects": len(close)}


def astray_objects(original: SceneSpec, twin: SceneSpec, distance_m: float = 0.04) -> int:
    """Twin objects whose centre is farther than ``distance_m`` (table plane) from every
    original object's: spurious objects of the reconstruction."""
    if not twin.objects:
        return 0
    if not original.objects:
        return len(twin.objects)
    A = np.array([o.position[:2] for o in original.objects])
    B = np.array([o.position[:2] for o in twin.objects])
    return int((np.linalg.norm(B[:, None] - A[None], axis=2).min(axis=1) > distance_m).sum())


@dataclass
class Stability:
    """Outcome of the forward simulation of a twin: ``unstable`` = some object fell."""

    unstable: bool
    n_fallen: int
    max_tilt_deg: float
    max_drift_m: float
    objects: list[dict] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"unstable": self.unstable, "n_fallen": self.n_fallen, "max_tilt_deg": self.max_tilt_deg,
                "max_drift_m": self.max_drift_m, "objects": self.objects}


def stability(spec: SceneSpec, db: ObjectDatabase, cfg: StabilityConfig = StabilityConfig()) -> Stability:
    """Forward-simulate ``spec`` (see the module docstring)."""
    if not spec.objects:
        return Stability(False, 0, 0.0, 0.0)
    r = check_stability(spec, db, cfg)
    return Stability(r.any_fallen, r.n_fallen, max(o.tilt_deg for o in r.objects), r.max_drift_m,
                     [dict(o.__dict__) for o in r.objects])


@dataclass
class TwinMetrics:
    """Scene Chamfer, per-object Chamfer and stability of one reconstruction."""

    scene: Chamfer
    objects: list[dict]
    stability: Stability | None

    def to_json(self) -> dict:
        return {"scene": self.scene.to_json(), "objects": self.objects,
                "stability": None if self.stability is None else self.stability.to_json()}


def evaluate_twin(original: SceneSpec, twin: SceneSpec, db: ObjectDatabase, *, simulate: bool = True,
                  stability_cfg: StabilityConfig = StabilityConfig(), chamfer_cfg: ChamferConfig = ChamferConfig(),
                  by: Literal["auto", "instance", "centre"] = "auto") -> TwinMetrics:
    """All metrics of ``twin`` against ``original`` (both with models in ``db``)."""
    return TwinMetrics(scene_chamfer(original, twin, db, cfg=chamfer_cfg),
                       per_object_chamfer(original, twin, db, by=by, cfg=chamfer_cfg),
                       stability(twin, db, stability_cfg) if simulate else None)
