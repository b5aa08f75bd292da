"""Physically valid twins: upright, resting on the table, no interpenetration (thesis 4.2).

The thesis's reconstructions fell over in 4 of 30 scenes because of small pose errors:
slightly tilted objects, and neighbours whose estimated sizes made their meshes overlap.
:func:`refine_scene` removes both causes while staying near the observations:

1. **Upright**: each object is turned by the smallest rotation that takes its canonical up
   axis (y) to the table normal (world +z), which keeps its heading (a mug's handle).
2. **Support**: it is moved along z until its collision hulls rest on the table top
   (plus ``support_clearance_m``).
3. **Separation**: pairs whose collision hulls (the ones SAPIEN simulates) overlap, or come
   closer than ``too_close_fraction`` x ``clearance_m``, are pushed ``clearance_m`` apart
   by the smallest translation in the table plane
   (:func:`recon.collision.separating_translation`, exact for the convex parts), split
   equally between the two, Gauss-Seidel over the pairs, deepest first, for up to
   ``max_iterations`` sweeps (and ``max_separations`` searches in all). No object moves
   farther than ``max_translation_m`` from its observed position. Pairs still overlapping then shrink uniformly by ``shrink_step`` (at
   most down to ``min_scale`` of the matched size) and the sweeps resume. An interpenetrating
   pair that even this cannot separate loses its lower-scoring object (``drop_unresolved``),
   so the result is always free of penetration; a pair left only closer than the clearance
   keeps both objects.
4. **Verification**: SAPIEN forward simulation (:func:`data.sim.check_stability`, 2 s,
   fallen at 18 deg).

The :class:`RefineReport` lists per object what changed: translation, tilt correction,
scale factor and how many pushes it received.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from data.conventions import quat_wxyz_from_matrix
from data.rotations import rodrigues
from data.scene_spec import PlacedObject, SceneSpec
from data.sim import StabilityConfig
from recon.collision import FacetCache, PosedHulls, overlapping_pairs, pose_hulls, separating_translation

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from data.objects.model import ObjectModel

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RefineConfig:
    """Refinement settings (metres, degrees).

    ``clearance_m`` gap left between separated hulls: 8 mm. The scene sampler leaves at
    least 5 mm between footprints, and the grasp planner's lift check (the held object's
    collision hulls against a 2 mm octree of the neighbours' surface samples) needs a
    margin beyond that: at 1 mm it found twin objects in contact and could not lift them
    (22 of 203 twin attempts failed so on the 30 test scenes); at 5 mm, pushing only pairs
    closer than half of it, the fused all-views twins kept 34 of 211 objects within 4 mm of
    a neighbour (the true scenes: none) and 25 of their 203 attempts failed to plan, mostly
    the lift; at 8 mm with ``too_close_fraction`` 0.9: none within 4 mm, 5 failed to plan,
    success 70.4 -> 81.8 % (top-down 72.9 -> 73.4 %; ``benchmarks/results/twin_grasp_30.md``).
    ``too_close_fraction``: hulls closer than this share of ``clearance_m`` count as
    overlapping and are pushed apart to ``clearance_m`` (below 1, so that a pair just
    separated is not pushed again for rounding).
    ``max_iterations`` separation sweeps per scale level; ``directions`` in-plane
    directions tried per push. ``max_separations`` bounds the separation searches of one
    scene (each a fraction of a second for two 30-part meshes): a poor detector's twin of
    eleven boxes piled into each other asked for 1101 (233 s, sweeping without converging
    at every scale level; 76 s with the budget, ``benchmarks/results/refine.md``) where the
    shipped model's twins of the 50 grasp scenes needed at most five sweeps. When the budget
    is spent, pairs still interpenetrating lose their lower-scoring object as if no push or
    shrink could separate them.
    """

    upright: bool = True
    support_clearance_m: float = 0.0005
    clearance_m: float = 0.008
    too_close_fraction: float = 0.9
    max_iterations: int = 30
    max_translation_m: float = 0.04
    shrink_step: float = 0.02
    min_scale: float = 0.85
    directions: int = 72
    max_separations: int = 200
    drop_unresolved: bool = True
    verify: bool = True
    stability: StabilityConfig = StabilityConfig()

    def __post_init__(self) -> None:
        if not 0 < self.min_scale <= 1 or not 0 < self.shrink_step < 1:
            raise ValueError(f"RefineConfig: need 0 < min_scale <= 1 and 0 < shrink_step < 1, got {self}")
        if self.max_iterations < 1 or self.max_separations < 0 or self.max_translation_m < 0 or self.clearance_m < 0:
            raise ValueError(f"RefineConfig: invalid bounds {self}")
        if not 0 <= self.too_close_fraction < 1:
            raise ValueError(f"RefineConfig: too_close_fraction must be in [0, 1), got {self.too_close_fraction}")


@dataclass
class ObjectChange:
    """What the refinement did to one object (world frame, metres, degrees)."""

    instance_id: int
    category: str
    model_id: str
    translation_m: list[float]
    in_plane_m: float
    z_shift_m: float
    tilt_correction_deg: float
    scale_factor: float
    pushes: int
    dropped: bool = False


@dataclass
class RefineReport:
    """Per-object changes, the penetrations before and after, iterations and the simulation."""

    objects: list[ObjectChange] = field(default_factory=list)
    initial_penetrations: list[dict] = field(default_factory=list)
    remaining_penetrations: list[dict] = field(default_factory=list)
    iterations: int = 0
    shrink_rounds: int = 0
    separations: int = 0
    stability: dict | None = None
    seconds: float = 0.0

    @property
    def resolved(self) -> bool:
        return not self.remaining_penetrations

    def to_json(self) -> dict:
        return {"resolved": self.resolved, "iterations": self.iterations, "shrink_rounds": self.shrink_rounds,
                "separations": self.separations,
                "initial_penetrations": self.initial_penetrations,
                "remaining_penetrations": self.remaining_penetrations,
                "objects": [o.__dict__ for o in self.objects], "stability": self.stability, "seconds": self.seconds}


def upright_rotation(R: np.ndarray) -> tuple[np.ndarray, float]:
    """(R', angle_deg): ``R`` turned by the smallest rotation taking its column y to +z."""
    u = R[:, 1] / np.linalg.norm(R[:, 1])
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.clip(u @ z, -1.0, 1.0))
    angle = math.degrees(math.acos(c))
    axis = np.cross(u, z)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        if c > 0:
            return R.copy(), 0.0
        axis = R[:, 0] - (R[:, 0] @ z) * z  # upside down: flip about a horizontal axis
        axis /= np.linalg.norm(axis)
        s, c = 0.0, -1.0
    else:
        axis /= s
    return rodrigues(axis, c, s) @ R, angle


@dataclass
class _Body:
    obj: PlacedObject
    model: ObjectModel
    R: np.ndarray
    p: np.ndarray
    factor: float
    hulls: PosedHulls
    observed_xy: np.ndarray
    score: float
    pushes: int = 0

    def placed(self) -> PlacedObject:
        return replace(self.obj, position=tuple(self.p), quaternion=tuple(quat_wxyz_from_matrix(self.R)),
                       scale=self.obj.scale * self.factor)

    def rebuild(self, top_z: float, clearance: float) -> None:
        """Recompute the hulls after a rotation or scale change and rest on the table."""
        self.hulls = pose_hulls(self.model, self.placed())
        dz = top_z + clearance - self.hulls.min_z
        self.p = self.p + [0.0, 0.0, dz]
        self.hulls = self.hulls.translated([0.0, 0.0, dz])

    def move(self, d: np.ndarray, max_dist: float) -> np.ndarray:
        """Translate in-plane by ``d`` within ``max_dist`` of the observation; the applied move."""
        target = self.p[:2] + d[:2]
        off = target - self.observed_xy
        n = float(np.linalg.norm(off))
        if n > max_dist:
            target = self.observed_xy + off * (max_dist / n)
        applied = np.array([target[0] - self.p[0], target[1] - self.p[1], 0.0])
        self.p = self.p + applied
        self.hulls = self.hulls.translated(applied)
        return applied


def _penetrations(bodies: list[_Body], margin: float, cache: FacetCache) -> list[tuple[float, int, int]]:
    """(depth, i, j) of every overlapping pair (hulls grown by ``margin``), deepest first."""
    return overlapping_pairs([b.hulls for b in bodies], margin, cache)


def _records(bodies: list[_Body], pens: list[tuple[float, int, int]], margin: float) -> list[dict]:
    return [{"a": bodies[i].obj.instance_id, "b": bodies[j].obj.instance_id, "depth_mm": 1000.0 * max(d - margin, 0.0)}
            for d, i, j in pens]


def refine_scene(spec: SceneSpec, db: ObjectDatabase, cfg: RefineConfig = RefineConfig(),
                 scores: dict[int, float] | None = None) -> tuple[SceneSpec, RefineReport]:
    """A physically valid copy of ``spec`` and what changed (see the module docstring).

    ``scores`` (instance id -> detection score) decides which object of an inseparable pair
    is dropped (the lower one; default: the later one).
    """
    t0 = time.perf_counter()
    top_z = spec.table.top_z
    report = RefineReport()
    bodies: list[_Body] = []
    tilts: list[float] = []
    for k, o in enumerate(spec.objects):
        model = db.get(o.category, o.model_id)
        R = o.pose[:3, :3]
        tilt = 0.0
        if cfg.upright:
            R, tilt = upright_rotation(R)
        b = _Body(o, model, R, np.asarray(o.position, dtype=np.float64), 1.0, None, np.zeros(2),  # type: ignore[arg-type]
                  (scores or {}).get(o.instance_id, -k))
        b.rebuild(top_z, cfg.support_clearance_m)
        b.observed_xy = b.p[:2].copy()
        bodies.append(b)
        tilts.append(tilt)

    # A pair counts as overlapping when its hulls are closer than a share of the clearance
    # the pushes leave, so that a pair just separated is not pushed again for rounding.
    margin = cfg.too_close_fraction * cfg.clearance_m
    cache = FacetCache()  # the pushes only translate: each part pair's hull is computed once per scale
    report.initial_penetrations = _records(bodies, _penetrations(bodies, 0.0, cache), 0.0)
    pens = _penetrations(bodies, margin, cache)
    dropped: set[int] = set()
    budget_spent = False
    while pens:
        for _ in range(cfg.max_iterations):
            if report.separations >= cfg.max_separations:
                break
            report.iterations += 1
            moved = 0.0
            for _, i, j in pens[:cfg.max_separations - report.separations]:
                report.separations += 1
                # Farther than both may still go (each within max_translation_m of its
                # observation) no push can separate the pair: shrinking or dropping must.
                reach = 2 * cfg.max_translation_m + cfg.clearance_m + sum(
                    float(np.linalg.norm(bodies[k].p[:2] - bodies[k].observed_xy)) for k in (i, j))
                try:
                    sep = separating_translation(bodies[i].hulls, bodies[j].hulls, cfg.clearance_m, cfg.directions,
                                                 max_distance=reach, cache=cache)
                except ValueError:
                    continue
                if sep.distance == 0:
                    continue
                a = bodies[i].move(-0.5 * sep.vector, cfg.max_translation_m)
                rest = sep.vector + a  # what i could not take (it sits at its bound), j takes
                b = bodies[j].move(rest, cfg.max_translation_m)
                bodies[i].pushes += 1
                bodies[j].pushes += 1
                moved += float(np.linalg.norm(a) + np.linalg.norm(b))
            pens = [p for p in _penetrations(bodies, margin, cache) if p[1] not in dropped and p[2] not in dropped]
            if not pens or moved < 1e-7:  # resolved, or everyone involved sits at its bound
                break
        if not pens:
            break
        involved = {i for _, i, j in pens} | {j for _, i, j in pens}
        shrinkable = [i for i in involved if bodies[i].factor * (1 - cfg.shrink_step) >= cfg.min_scale - 1e-9]
        if report.separations >= cfg.max_separations:
            if not budget_spent:
                log.warning("refine: the budget of %d separation searches is spent with %d pairs too close",
                            cfg.max_separations, len(pens))
                budget_spent = True
            shrinkable = []  # out of budget: no push would follow the shrink
        if shrinkable:
            report.shrink_rounds += 1
            for i in shrinkable:
                bodies[i].factor *= 1 - cfg.shrink_step
                bodies[i].rebuild(top_z, cfg.support_clearance_m)
        elif cfg.drop_unresolved:
            # Only an interpenetrating pair costs an object; one merely closer than the
            # margin stays as it is.
            touching = [p for p in _penetrations(bodies, 0.0, cache) if p[1] not in dropped and p[2] not in dropped]
            if not touching:
                break
            d, i, j = touching[0]
            victim = i if bodies[i].score < bodies[j].score else j
            log.warning("refine: dropping %s/%s #%d: it cannot be separated from #%d (%.1f mm)",
                        bodies[victim].obj.category, bodies[victim].obj.model_id, bodies[victim].obj.instance_id,
                        bodies[i if victim == j else j].obj.instance_id, 1000 * d)
            dropped.add(victim)
            bodies[victim].hulls = bodies[victim].hulls.translated([0.0, 0.0, 1e3])  # out of everyone's way
        else:
            break
        pens = [p for p in _penetrations(bodies, margin, cache) if p[1] not in dropped and p[2] not in dropped]

    report.remaining_penetrations = _records(bodies, [p for p in _penetrations(bodies, 0.0, cache)
                                                      if p[1] not in dropped and p[2] not in dropped], 0.0)
    objects = []
    for k, b in enumerate(bodies):
        o = b.obj
        moved = b.p - np.asarray(o.position)
        report.objects.append(ObjectChange(
            instance_id=o.instance_id, category=o.category, model_id=o.model_id, translation_m=moved.tolist(),
            in_plane_m=float(np.linalg.norm(moved[:2])), z_shift_m=float(moved[2]), tilt_correction_deg=tilts[k],
            scale_factor=b.factor, pushes=b.pushes, dropped=k in dropped))
        if k not in dropped:
            objects.append(b.placed())
    out = replace(spec, objects=objects, provenance={**spec.provenance, "refined": True})
    if cfg.verify and objects:
        from recon.metrics import stability

        report.stability = stability(out, db, cfg.stability).to_json()
    report.seconds = time.perf_counter() - t0
    out.provenance["refinement"] = report.to_json()
    return out, report
