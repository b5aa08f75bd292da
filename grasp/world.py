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

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from data.conventions import tilt_deg
from data.scene_spec import SceneSpec
from data.sim import PhysicsConfig, SimScene, build_scene, new_scene
from grasp.robot import PandaAssets, PandaRobot, RobotConfig, load_panda

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase

HOME_QPOS: tuple[float, ...] = (0.0, -0.75, 0.0, -2.3, 0.0, 1.55, 0.785, 0.04, 0.04)
"""Arm raised, hand pointing down, fingers open: the TCP 0.315 m in front of the base and
0.5 m above the table, higher than every object and out of the shoulder camera's view
(the Panda's ``rest_qpos`` puts the hand 0.17 m above the table, inside the clutter)."""

BASE_XYZ: tuple[float, float, float] = (-0.5, 0.0, 0.0)
"""Robot base of the grasp world: 0.5 m behind the table centre (ManiSkill's -0.615 leaves
top-down pre-grasps over the far corners of the 0.45 m object region out of reach: 55 of
75 test poses reachable there, 70 of 75 from here)."""


GRIP_FORCE = 40.0
"""Force limit (N) of each finger drive in the grasp world: the squeeze on a held object
(the Franka hand grips with 70 N continuous). ManiSkill's 100 N per finger makes PhysX
jitter light objects in the grasp: a mug and a bottle held 0.2 m up kept rotating at
0.2-0.4 rad/s, and stood still at 40 N."""


def _default_robot() -> RobotConfig:
    return RobotConfig(base_xyz=BASE_XYZ, rest_qpos=HOME_QPOS, gripper_force_limit=GRIP_FORCE,
                       shoulder_target=(-BASE_XYZ[0], -BASE_XYZ[1], 0.0))  # base frame: the table centre


@dataclass(frozen=True)
class WorldConfig:
    """What the grasp world is made of.

    * ``physics``: solver, time step and the object / table friction
      (:class:`data.sim.PhysicsConfig`); the finger pads' friction is in ``robot``.
    * ``robot``: the Panda (:class:`grasp.robot.RobotConfig`) at :data:`BASE_XYZ`, gripping
      with :data:`GRIP_FORCE`; its ``rest_qpos`` is the home pose every attempt starts from.
    * ``settle_s``: seconds simulated before the attempt (the generator drops objects
      0.5 mm above the table).
    * ``ambient_light`` / ``sun_direction`` / ``sun_color``: lighting of rendered worlds.
    """

    physics: PhysicsConfig = PhysicsConfig()
    robot: RobotConfig = field(default_factory=_default_robot)
    settle_s: float = 0.25
    ambient_light: tuple[float, float, float] = (0.5, 0.5, 0.5)
    sun_direction: tuple[float, float, float] = (0.3, 0.2, -1.0)
    sun_color: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        if self.settle_s < 0:
            raise ValueError(f"WorldConfig.settle_s must be >= 0, got {self.settle_s}")

    @property
    def settle_steps(self) -> int:
        return int(math.ceil(self.settle_s / self.physics.timestep - 1e-9))


_RENDER_KEEPALIVE: Any = None


def keep_renderer_warm() -> None:
    """Keep one tiny rendered scene alive for the rest of the process.

    When the last SAPIEN scene with a renderer is freed, the renderer's pipelines go with
    it, and the next scene's first picture rebuilds them: 10-13 s on the CPU (lavapipe)
    for every attempt of the observation baseline, which builds a fresh world each time.
    An 8x8 camera that has taken one picture keeps them (the first one still costs that
    once per process).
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
