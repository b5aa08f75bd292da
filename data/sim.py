"""The one place that turns a :class:`~data.scene_spec.SceneSpec` into a SAPIEN scene, and
the one stability check.

The scene sampler, the renderer, the reconstruction's stability metric and the grasp world
all call :func:`build_scene` / :func:`check_stability`; none builds its own.

Physics: the table is a static box whose top face is ``z = table.top_z``; every object is a
dynamic rigid body made of the model's convex collision parts, scaled by the placement's
``mesh_scale``, with the model's mass (scaled by the volume factor). Friction and solver
settings come from :class:`PhysicsConfig`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING

import numpy as np
import sapien

from data.conventions import configure_cpu_vulkan, tilt_deg
from data.physics import PhysicsConfig
from data.scene_spec import PlacedObject, SceneSpec

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from data.objects.model import Material, ObjectModel, VisualPart


@dataclass(frozen=True)
class StabilityConfig:
    """Forward simulation of a scene at rest (thesis 2.2.2 / 2.2.3 / 3.3.1).

    An object *fell* if it tilts ``tilt_limit_deg`` (18 = 0.1 pi) or more; it *drifted* if
    its centre moved more than ``drift_limit_m``.
    """

    duration_s: float = 2.0
    tilt_limit_deg: float = 18.0
    drift_limit_m: float = 0.01


@dataclass
class ObjectMotion:
    """How one object moved during a stability run."""

    instance_id: int
    category: str
    model_id: str
    tilt_deg: float
    tilt_change_deg: float
    drift_m: float
    fell: bool
    drifted: bool


@dataclass
class StabilityReport:
    """Per-object motion of a stability run; ``stable`` = nobody fell and nobody drifted."""

    objects: list[ObjectMotion] = field(default_factory=list)
    final_poses: dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def n_fallen(self) -> int:
        return sum(o.fell for o in self.objects)

    @property
    def any_fallen(self) -> bool:
        return self.n_fallen > 0

    @property
    def max_drift_m(self) -> float:
        return max((o.drift_m for o in self.objects), default=0.0)

    @property
    def stable(self) -> bool:
        return not any(o.fell or o.drifted for o in self.objects)

    def to_json(self) -> dict:
        return {
            "stable": self.stable,
            "n_fallen": self.n_fallen,
            "max_drift_m": self.max_drift_m,
            "objects": [o.__dict__ for o in self.objects],
        }


@dataclass
class SimScene:
    """A SAPIEN scene built from a spec: the scene, the table and the object entities.

    ``objects`` maps instance id -> entity; ``entity_to_instance`` maps an entity's
    ``per_scene_id`` (the actor channel of SAPIEN's segmentation) -> instance id;
    ``handle_visual_ids`` maps instance id -> per-scene ids of its handle render shapes.
    """

    scene: sapien.Scene
    spec: SceneSpec
    table: sapien.Entity
    objects: dict[int, sapien.Entity]
    models: dict[int, ObjectModel]
    entity_to_instance: dict[int, int]
    has_renderer: bool
    physics: PhysicsConfig

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.scene.step()

    def object_pose(self, instance_id: int) -> np.ndarray:
        """4x4 ``T_world_from_canonical`` of an object now."""
        return self.objects[instance_id].pose.to_transformation_matrix()

    def object_poses(self) -> dict[int, np.ndarray]:
        return {i: self.object_pose(i) for i in self.objects}

    def body(self, instance_id: int) -> sapien.physx.PhysxRigidDynamicComponent:
        return self.objects[instance_id].find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)

    def velocities(self, instance_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(linear m/s, angular rad/s) world-frame velocity of an object."""
        b = self.body(instance_id)
        return np.asarray(b.get_linear_velocity()), np.asarray(b.get_angular_velocity())

    def current_spec(self) -> SceneSpec:
        """The spec with every object at its current simulated pose."""
        objs = []
        for o in self.spec.objects:
            T = self.object_pose(o.instance_id)
            objs.append(PlacedObject.from_pose(o.category, o.model_id, T, scale=o.scale,
                                               extents_scale=o.extents_scale, instance_id=o.instance_id))
        return SceneSpec(scene_id=self.spec.scene_id, table=self.spec.table, objects=objs, seed=self.spec.seed,
                         object_db=self.spec.object_db, provenance=dict(self.spec.provenance))


def _render_material(material) -> sapien.render.RenderMaterial:
    m = sapien.render.RenderMaterial(base_color=list(material.base_color), roughness=float(material.roughness),
                                     metallic=float(material.metallic))
    if material.texture is not None:
        m.base_color_texture = sapien.render.RenderTexture2D(str(material.texture))
    return m


def new_scene(render: bool, physics: PhysicsConfig = PhysicsConfig()) -> sapien.Scene:
    """An empty SAPIEN scene; physics-only (no renderer, no visuals allowed) unless ``render``."""
    _apply_physx_config(physics)
    if render:
        configure_cpu_vulkan()
        scene = sapien.Scene()
    else:
        scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    scene.set_timestep(physics.timestep)
    return scene


def _apply_physx_config(physics: PhysicsConfig) -> None:
    # SAPIEN reads these process-wide settings when a scene / body / shape is created.
    sapien.physx.set_scene_config(gravity=np.asarray(physics.gravity, dtype=np.float32),
                                  enable_enhanced_determinism=True)
    sapien.physx.set_body_config(solver_position_iterations=physics.solver_position_iterations,
                                 solver_velocity_iterations=physics.solver_velocity_iterations)
    sapien.physx.set_shape_config(contact_offset=physics.contact_offset, rest_offset=physics.rest_offset)


def add_table(scene: sapien.Scene, spec: SceneSpec, physics: PhysicsConfig, render: bool) -> sapien.Entity:
    """A static box table with its top face at ``spec.table.top_z``."""
    t = spec.table
    half = [t.size[0] / 2, t.size[1] / 2, t.thickness / 2]
    mat = scene.create_physical_material(*physics.table_friction, physics.restitution)
    b = scene.create_actor_builder()
    b.add_box_collision(half_size=half, material=mat)
    if render:
        b.add_box_visual(half_size=half, material=sapien.render.RenderMaterial(base_color=list(t.color), roughness=0.8))
    b.set_initial_pose(sapien.Pose([0.0, 0.0, t.top_z - t.thickness / 2]))
    return b.build_static(name="table")


def add_object(scene: sapien.Scene, obj: PlacedObject, model: ObjectModel, physics: PhysicsConfig,
               render: bool, material_override: Callable[[VisualPart], Material] | None = None,
               kinematic: bool = False) -> sapien.Entity:
    """One object as a dynamic (or kinematic) body; visuals only when ``render``.

    Visual parts are named ``"<role>"`` so the renderer can find a mug's handle.
    """
    scale = [float(v) for v in obj.mesh_scale]
    mat = scene.create_physical_material(*physics.object_friction, physics.restitution)
    b = scene.create_actor_builder()
    # Density from the model's mass over its hulls' volume: mass and inertia stay consistent
    # and scale with the placement's volume factor.
    density = float(model.mass) / collision_volume(model)
    for part in model.collision_parts:
        b.add_convex_collision_from_file(str(part), scale=scale, material=mat, density=density)
    if render:
        for part in model.visual_parts:
            material = material_override(part) if material_override is not None else part.material
            b.add_visual_from_file(str(part.file), scale=scale, material=_render_material(material), name=part.role)
    if kinematic:
        b.set_physx_body_type("kinematic")
    b.set_initial_pose(sapien.Pose(obj.pose))
    entity = b.build(name=f"{obj.category}/{obj.model_id}#{obj.instance_id}")
    body = entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
    if body is not None and not kinematic:
        # PhysX's cooked hulls differ slightly in volume from ours: pin the mass exactly and
        # keep the inertia consistent with it.
        want = float(model.mass) * float(np.prod(scale))
        have = float(body.get_mass())
        body.set_mass(want)
        body.set_inertia(np.asarray(body.get_inertia()) * (want / have))
    return entity


_HULL_VOLUME: dict[str, float] = {}


def collision_volume(model: ObjectModel) -> float:
    """Summed volume (m^3) of a model's convex collision parts, cached per process."""
    key = str(model.path)
    if key not in _HULL_VOLUME:
        vol = float(sum(abs(m.volume) for m in model.collision_meshes()))
        if not vol > 0:
            raise ValueError(f"model {model.category}/{model.model_id}: collision parts have no volume")
        _HULL_VOLUME[key] = vol
    return _HULL_VOLUME[key]


def build_scene(spec: SceneSpec, db: ObjectDatabase, *, render: bool = False,
                physics: PhysicsConfig = PhysicsConfig(),
                material_override: Callable[[int, VisualPart], Material] | None = None,
                scene: sapien.Scene | None = None) -> SimScene:
    """SAPIEN scene of ``spec`` with models from ``db``.

    ``render`` adds visuals (and needs the Vulkan renderer); ``material_override(instance_id,
    part)`` may replace a visual part's material (the renderer's per-scene randomisation);
    ``scene`` lets a caller (the grasp world) add the objects to a scene it already made.
    Raises ``ValueError`` naming an object whose model is not in ``db``.
    """
    scene = scene if scene is not None else new_scene(render, physics)
    table = add_table(scene, spec, physics, render)
    objects: dict[int, sapien.Entity] = {}
    models: dict[int, ObjectModel] = {}
    for obj in spec.objects:
        try:
            model = db.get(obj.category, obj.model_id)
        except (KeyError, ValueError) as e:
            raise ValueError(f"scene {spec.scene_id}: object {obj.instance_id} ({obj.category}/{obj.model_id}): {e}") from None
        override = None if material_override is None else partial(material_override, obj.instance_id)
        objects[obj.instance_id] = add_object(scene, obj, model, physics, render, override)
        models[obj.instance_id] = model
    return SimScene(
        scene=scene,
        spec=spec,
        table=table,
        objects=objects,
        models=models,
        entity_to_instance={e.per_scene_id: i for i, e in objects.items()},
        has_renderer=render,
        physics=physics,
    )


def measure_motion(sim: SimScene, start: dict[int, np.ndarray], cfg: StabilityConfig) -> StabilityReport:
    """Compare the objects' poses now with ``start`` (instance id -> 4x4)."""
    report = StabilityReport()
    for o in sim.spec.objects:
        T0, T1 = start[o.instance_id], sim.object_pose(o.instance_id)
        tilt0, tilt1 = tilt_deg(T0[:3, :3]), tilt_deg(T1[:3, :3])
        drift = float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))
        report.objects.append(ObjectMotion(
            instance_id=o.instance_id, category=o.category, model_id=o.model_id, tilt_deg=tilt1,
            tilt_change_deg=abs(tilt1 - tilt0), drift_m=drift, fell=tilt1 >= cfg.tilt_limit_deg,
            drifted=drift > cfg.drift_limit_m))
        report.final_poses[o.instance_id] = T1
    return report


def check_stability(spec: SceneSpec, db: ObjectDatabase, cfg: StabilityConfig = StabilityConfig(),
                    physics: PhysicsConfig = PhysicsConfig()) -> StabilityReport:
    """Forward-simulate ``spec`` for ``cfg.duration_s`` in a physics-only scene and report
    each object's tilt (vs world +z) and drift (metres)."""
    sim = build_scene(spec, db, render=False, physics=physics)
    start = sim.object_poses()
    sim.step(int(math.ceil(cfg.duration_s / physics.timestep)))
    return measure_motion(sim, start, cfg)
