"""The grasp world: a :class:`~data.scene_spec.SceneSpec` in SAPIEN with the Panda beside it.

:class:`GraspWorld` builds the scene through :func:`data.sim.build_scene` (the one
SceneSpec -> SAPIEN path) into a scene that already holds the robot, then lets the
objects settle for ``WorldConfig.settle_s`` with the arm held at its home pose. Every
attempt starts from that settled state, so "before" in the success test means "after
settling".

Physics-only by default (no renderer, no visuals: the fast path of the twin methods);
``render=True`` adds visuals, lights and the robot's shoulder and gripper cameras for
the observation-based baseline.

Determinism: PhysX runs with enhanced determinism (:func:`data.sim.new_scene`), bodies
are created in a fixed order (robot, table, objects in spec order) and nothing else is
random, so the same spec and config give the same simulation bit for bit in every run of
the same build.

Frames: world (z up, table top ``z = spec.table.top_z``, metres); the robot base at
``WorldConfig.robot.base_pose``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from data.conventions import tilt_deg
from data.scene_spec import SceneSpec
from data.sim import SimScene, build_scene, new_scene
from grasp.config import WorldConfig
from grasp.panda_assets import PandaAssets
from grasp.robot import PandaRobot, load_panda

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase

_RENDER_KEEPALIVE: Any = None


def keep_renderer_warm() -> None:
    """Keep one 8x8 rendered scene, whose camera has taken a picture, alive for the rest of
    the process (idempotent).

    It holds SAPIEN's renderer pipelines, which go with the last scene that renders: a
    rendered world built after that (every attempt of the observation baseline builds one)
    would rebuild them at its first picture, 10-13 s on the CPU (lavapipe). The process's
    first picture still pays that once.
    """
    global _RENDER_KEEPALIVE
    if _RENDER_KEEPALIVE is None:
        scene = new_scene(True)
        cam = scene.add_camera("keepalive", 8, 8, 1.0, 0.01, 1.0)
        scene.update_render()
        cam.take_picture()
        cam.get_picture("Position")
        _RENDER_KEEPALIVE = (scene, cam)


class GraspWorld:
    """A settled SAPIEN scene of ``spec`` with the Panda at its home pose.

    Attributes: ``scene`` (sapien.Scene), ``sim`` (:class:`data.sim.SimScene`: objects,
    poses, velocities), ``robot`` (:class:`grasp.robot.PandaRobot`), ``spec``,
    ``config``, ``start_poses`` (instance id -> 4x4 world pose after settling),
    ``step_count`` (physics steps since construction, settling included).
    """

    def __init__(self, spec: SceneSpec, db: ObjectDatabase, config: WorldConfig | None = None, *,
                 render: bool = False, assets: PandaAssets | None = None):
        self.spec = spec
        self.config = config or WorldConfig()
        self.render = bool(render)
        cfg = self.config
        if self.render:
            keep_renderer_warm()
        self.scene = new_scene(self.render, cfg.physics)
        if self.render:
            self.scene.set_ambient_light(list(cfg.ambient_light))
            self.scene.add_directional_light(list(cfg.sun_direction), list(cfg.sun_color), shadow=False)
        assets = assets or PandaAssets.ensure(cfg.robot.tcp_offset)
        self.robot: PandaRobot = load_panda(self.scene, config=cfg.robot, assets=assets)
        self.sim: SimScene = build_scene(spec, db, render=self.render, physics=cfg.physics, scene=self.scene)
        self.step_count = 0
        self.step(cfg.settle_steps)
        self.start_poses: dict[int, np.ndarray] = self.sim.object_poses()

    # ------------------------------------------------------------------ simulation

    @property
    def timestep(self) -> float:
        return float(self.config.physics.timestep)

    @property
    def time(self) -> float:
        """Seconds simulated since construction (settling included)."""
        return self.step_count * self.timestep

    def step(self, n: int = 1) -> None:
        """``n`` physics steps with the robot's gravity compensation (always through here:
        SAPIEN's joint forces persist between steps)."""
        self.robot.step(n)
        self.step_count += int(n)

    # ------------------------------------------------------------------ objects

    @property
    def instance_ids(self) -> list[int]:
        return [o.instance_id for o in self.spec.objects]

    def placed(self, instance_id: int) -> Any:
        """The spec's :class:`~data.scene_spec.PlacedObject` of ``instance_id``."""
        for o in self.spec.objects:
            if o.instance_id == instance_id:
                return o
        raise KeyError(f"scene {self.spec.scene_id} has no object with instance id {instance_id}; "
                       f"ids: {self.instance_ids}")

    def object_pose(self, instance_id: int) -> np.ndarray:
        """4x4 world ``T_world_from_canonical`` now."""
        if instance_id not in self.sim.objects:
            self.placed(instance_id)  # raises with the scene's ids
        return self.sim.object_pose(instance_id)

    def object_velocity(self, instance_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(linear m/s, angular rad/s) world velocities now."""
        return self.sim.velocities(instance_id)

    def object_tilt_deg(self, instance_id: int) -> float:
        return tilt_deg(self.object_pose(instance_id)[:3, :3])

    def current_spec(self) -> SceneSpec:
        """The spec with every object at its simulated pose now (the planning input)."""
        return self.sim.current_spec()

    def entity_instance_map(self) -> dict[int, int]:
        """SAPIEN per-scene entity id -> instance id (the actor channel of segmentation)."""
        return dict(self.sim.entity_to_instance)

    def robot_entity_ids(self) -> set[int]:
        """Per-scene ids of the robot's link entities (to drop them from observations)."""
        return {int(link.entity.per_scene_id) for link in self.robot.articulation.links}
