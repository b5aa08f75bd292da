"""The fixed-base Franka Panda: cleaned assets, SAPIEN articulation, PD drives and cameras.

The cleaned URDF and SRDF it loads come from :mod:`grasp.panda_assets`.

Frames
------
World as in :mod:`data.conventions` (z up, table top z = 0, table centre x = y = 0). The
robot base (``panda_link0``) stands beside the table at ``RobotConfig.base_xyz`` facing
+x. The TCP frame is that of :mod:`grasp.gripper` (z approach, y closing axis).
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from data.conventions import (
    intrinsics_from_fovy,
    look_at_opencv,
    opencv_from_sapien_entity,
    quat_wxyz_from_matrix,
    rot_z,
    sapien_entity_from_opencv,
)
from grasp.panda_assets import HAND_LINK, TCP_LINK, TCP_OFFSET, PandaAssets

ARM_JOINTS: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
FINGER_LINKS: tuple[str, ...] = ("panda_leftfinger", "panda_rightfinger")
BASE_LINK = "panda_link0"
FINGER_MAX = 0.04
"""Upper limit of each finger joint (m); the opening is twice the joint position."""


# ============================================================================ config


@dataclass(frozen=True)
class CameraConfig:
    """A pinhole RGB-D camera: image size (pixels), vertical field of view (rad), clip planes (m)."""

    width: int = 640
    height: int = 480
    fovy: float = 2.0 * math.atan(240.0 / 577.5)  # the NOCS camera's fy = 577.5 at 480 rows
    near: float = 0.01
    far: float = 10.0

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"CameraConfig: image size must be positive, got {self.width}x{self.height}")
        if not 0 < self.fovy < math.pi:
            raise ValueError(f"CameraConfig.fovy must be in (0, pi) rad, got {self.fovy}")
        if not 0 < self.near < self.far:
            raise ValueError(f"CameraConfig: need 0 < near < far, got {self.near}, {self.far}")

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsics, OpenCV convention (:func:`data.conventions.intrinsics_from_fovy`)."""
        return intrinsics_from_fovy(self.width, self.height, self.fovy)


@dataclass(frozen=True)
class RobotConfig:
    """Everything tunable about the robot; defaults follow ManiSkill3's Panda agent.

    * ``base_xyz`` (m) and ``base_yaw`` (rad): pose of ``panda_link0`` in the world.
    * Drives: PD ``stiffness`` (N m/rad or N/m), ``damping``, ``force_limit`` (N m or N)
      for the seven arm joints and for each finger joint; ``joint_friction`` is PhysX's
      joint friction coefficient (its default 0.05 scales with the joint reaction forces
      and makes the arm creep towards its targets for seconds; 0 as in ManiSkill).
    * ``rest_qpos``: 7 arm angles (rad) + 2 finger positions (m, 0..0.04 each).
    * Contact: ``finger_friction`` (static = dynamic) and ``finger_restitution`` of the
      finger pads; ``finger_patch_radius`` / ``finger_min_patch_radius`` (m) give them
      torsional friction as in ManiSkill; ``link_friction`` for the other links.
    * ``tcp_offset`` (m): ``panda_tcp`` along ``panda_hand`` z.
    * Cameras (only built when the scene has a renderer, thesis Figure 2.1): the shoulder
      camera is fixed to the base at ``shoulder_eye`` looking at ``shoulder_target``
      (both in the base frame, m); the gripper camera rides on ``panda_hand`` with pose
      ``gripper_camera_pose`` = ``T_hand_from_cv`` (4x4 as nested tuples).
    """

    base_xyz: tuple[float, float, float] = (-0.615, 0.0, 0.0)
    base_yaw: float = 0.0
    rest_qpos: tuple[float, ...] = (
        0.0, math.pi / 8, 0.0, -5 * math.pi / 8, 0.0, 3 * math.pi / 4, math.pi / 4, 0.04, 0.04,
    )
    arm_stiffness: float = 1e3
    arm_damping: float = 1e2
    arm_force_limit: float = 100.0
    gripper_stiffness: float = 1e3
    gripper_damping: float = 1e2
    gripper_force_limit: float = 100.0
    joint_friction: float = 0.0
    finger_friction: float = 2.0
    finger_restitution: float = 0.0
    finger_patch_radius: float = 0.1
    finger_min_patch_radius: float = 0.1
    link_friction: float = 0.3
    tcp_offset: float = TCP_OFFSET
    shoulder_camera: CameraConfig = field(default_factory=lambda: CameraConfig(near=0.05))
    shoulder_eye: tuple[float, float, float] = (0.1, 0.45, 0.7)
    shoulder_target: tuple[float, float, float] = (0.615, 0.0, 0.0)
    gripper_camera: CameraConfig = field(default_factory=lambda: CameraConfig(near=0.01))
    gripper_camera_pose: tuple[tuple[float, ...], ...] = (
        # cv x = hand y, cv y = -hand x, cv z = hand z: looks along the approach, mounted
        # beside the hand (5.5 cm along its +x, 2 cm along z) like a wrist RGB-D sensor.
        (0.0, -1.0, 0.0, 0.055),
        (1.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 1.0, 0.02),
        (0.0, 0.0, 0.0, 1.0),
    )

    def __post_init__(self) -> None:
        if len(self.base_xyz) != 3:
            raise ValueError(f"RobotConfig.base_xyz must have 3 values, got {self.base_xyz!r}")
        if len(self.rest_qpos) != 9:
            raise ValueError(f"RobotConfig.rest_qpos must have 9 values (7 arm + 2 fingers), got {len(self.rest_qpos)}")
        for name in ("arm_stiffness", "arm_damping", "arm_force_limit", "gripper_stiffness",
                     "gripper_damping", "gripper_force_limit", "tcp_offset"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RobotConfig.{name} must be positive, got {getattr(self, name)!r}")
        for name in ("finger_friction", "finger_restitution", "link_friction", "joint_friction"):
            if getattr(self, name) < 0:
                raise ValueError(f"RobotConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        for f in self.rest_qpos[7:]:
            if not 0.0 <= f <= FINGER_MAX:
                raise ValueError(f"RobotConfig.rest_qpos finger value {f} outside [0, {FINGER_MAX}] m")
        T = np.asarray(self.gripper_camera_pose, dtype=float)
        if T.shape != (4, 4) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6):
            raise ValueError("RobotConfig.gripper_camera_pose must be a rigid 4x4 transform")

    @property
    def base_pose(self) -> np.ndarray:
        """4x4 world pose of the robot base."""
        T = np.eye(4)
        T[:3, :3] = rot_z(self.base_yaw)
        T[:3, 3] = self.base_xyz
        return T


# ============================================================================ cameras


@dataclass
class CameraObservation:
    """One RGB-D + segmentation capture.

    ``rgb`` uint8 (H, W, 3); ``depth`` float32 (H, W) metres along the optical axis,
    0 = nothing within the far plane; ``entity_ids`` / ``mesh_ids`` uint32 (H, W): SAPIEN
    per-scene entity ids and per-visual-shape ids (0 = background); ``K`` (3, 3), OpenCV
    convention; ``camera_pose`` = ``T_world_from_cv`` (4, 4).
    """

    rgb: np.ndarray
    depth: np.ndarray
    entity_ids: np.ndarray
    mesh_ids: np.ndarray
    K: np.ndarray
    camera_pose: np.ndarray

    def points_world(self) -> np.ndarray:
        """(M, 3) world points of the valid depth pixels (row-major order)."""
        from data.conventions import backproject

        pts = backproject(self.depth, self.K)[self.depth > 0]
        return pts @ self.camera_pose[:3, :3].T + self.camera_pose[:3, 3]


class RobotCamera:
    """A SAPIEN camera with OpenCV-convention outputs (see :class:`CameraObservation`)."""

    def __init__(self, name: str, component: Any, config: CameraConfig):
        self.name = name
        self.component = component
        self.config = config

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsics, OpenCV convention (integer pixel centres, unlike SAPIEN's own K)."""
        c = self.component
        return intrinsics_from_fovy(c.width, c.height, c.fovy)

    @property
    def pose(self) -> np.ndarray:
        """``T_world_from_cv`` (4, 4) now."""
        return opencv_from_sapien_entity(self.component.get_global_pose().to_transformation_matrix())

    def capture(self, update_render: bool = True) -> CameraObservation:
        """Render the current state; ``update_render=False`` when the caller already did."""
        if update_render:
            self.component.entity.scene.update_render()
        cam = self.component
        cam.take_picture()
        color = np.asarray(cam.get_picture("Color"))
        position = np.asarray(cam.get_picture("Position"))
        seg = np.asarray(cam.get_picture("Segmentation"))
        rgb = (np.clip(color[..., :3], 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        depth = (-position[..., 2]).astype(np.float32)
        depth[position[..., 3] >= 1.0] = 0.0  # z-buffer at the far plane: no surface
        return CameraObservation(rgb, depth, seg[..., 1].astype(np.uint32), seg[..., 0].astype(np.uint32),
                                 self.K, self.pose)


# ============================================================================ the robot


def _sapien_pose(T: np.ndarray) -> Any:
    import sapien

    T = np.asarray(T, dtype=np.float64)
    return sapien.Pose(T[:3, 3], quat_wxyz_from_matrix(T[:3, :3]))


def scene_has_renderer(scene: Any) -> bool:
    """True when ``scene`` has a render system (cameras and visuals are allowed)."""
    try:
        return scene.render_system is not None
    except RuntimeError:
        return False


class PandaRobot:
    """A Panda articulation in a SAPIEN scene with PD drives and gravity compensation.

    Joint order everywhere: the seven arm joints, then the two finger joints (m).
    """

    def __init__(self, scene: Any, articulation: Any, config: RobotConfig, assets: PandaAssets,
                 base_pose: np.ndarray):
        self.scene = scene
        self.articulation = articulation
        self.config = config
        self.assets = assets
        self.base_pose = np.asarray(base_pose, dtype=np.float64)
        self.links = {link.name: link for link in articulation.links}
        joints = {j.name: j for j in articulation.active_joints}
        names = [j.name for j in articulation.active_joints]
        if tuple(names) != ARM_JOINTS + FINGER_JOINTS:
            raise RuntimeError(f"{assets.urdf}: unexpected active joints {names}")
        self.arm_joints = [joints[n] for n in ARM_JOINTS]
        self.finger_joints = [joints[n] for n in FINGER_JOINTS]
        self.tcp_link = self.links[TCP_LINK]
        self.hand_link = self.links[HAND_LINK]
        self.cameras: dict[str, RobotCamera] = {}
        self._pad_centres: dict[str, np.ndarray] | None = None

    # ------------------------------------------------------------------ state

    @property
    def dof(self) -> int:
        return len(self.arm_joints) + len(self.finger_joints)

    def get_qpos(self) -> np.ndarray:
        """(9,) joint positions."""
        return np.asarray(self.articulation.get_qpos(), dtype=np.float64)

    def get_qvel(self) -> np.ndarray:
        return np.asarray(self.articulation.get_qvel(), dtype=np.float64)

    def set_qpos(self, qpos: np.ndarray, reset_targets: bool = True) -> None:
        """Teleport to ``qpos`` (9,), zero velocity; also make it the drive target."""
        q = np.asarray(qpos, dtype=np.float64).reshape(-1)
        if q.shape != (9,):
            raise ValueError(f"qpos must have 9 values (7 arm + 2 fingers), got shape {q.shape}")
        self.articulation.set_qpos(q.astype(np.float32))
        self.articulation.set_qvel(np.zeros(9, dtype=np.float32))
        if reset_targets:
            self.set_arm_target(q[:7])
            self.set_finger_target(q[7])

    def reset(self) -> None:
        """Back to the configured rest pose."""
        self.set_qpos(np.asarray(self.config.rest_qpos))

    # ------------------------------------------------------------------ control

    def set_arm_target(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> None:
        """PD targets of the seven arm joints (rad), optionally with velocity targets (rad/s)."""
        q = np.asarray(qpos, dtype=np.float64).reshape(-1)
        if q.shape != (7,):
            raise ValueError(f"arm target must have 7 values, got shape {q.shape}")
        v = np.zeros(7) if qvel is None else np.asarray(qvel, dtype=np.float64).reshape(-1)
        if v.shape != (7,):
            raise ValueError(f"arm velocity target must have 7 values, got shape {v.shape}")
        for j, qi, vi in zip(self.arm_joints, q, v, strict=True):
            j.set_drive_target(float(qi))
            j.set_drive_velocity_target(float(vi))

    def set_finger_target(self, position: float) -> None:
        """Target of each finger joint (m, clipped to 0..0.04); the opening is twice it."""
        p = float(np.clip(position, 0.0, FINGER_MAX))
        for j in self.finger_joints:
            j.set_drive_target(p)

    def open_gripper(self) -> None:
        self.set_finger_target(FINGER_MAX)

    def close_gripper(self) -> None:
        self.set_finger_target(0.0)

    @property
    def gripper_opening(self) -> float:
        """Current distance between the finger pads (m)."""
        return float(self.get_qpos()[7:].sum())

    def compensate_passive_forces(self) -> None:
        """Cancel gravity and Coriolis/centrifugal forces for the next physics step."""
        self.articulation.set_qf(
            self.articulation.compute_passive_force(gravity=True, coriolis_and_centrifugal=True)
        )

    def step(self, n: int = 1) -> None:
        """Advance the scene ``n`` physics steps, compensating passive forces before each."""
        for _ in range(int(n)):
            self.compensate_passive_forces()
            self.scene.step()

    # ------------------------------------------------------------------ kinematics

    def link_pose(self, name: str) -> np.ndarray:
        """4x4 world pose of link ``name``."""
        try:
            link = self.links[name]
        except KeyError:
            raise ValueError(f"no link {name!r}; links: {sorted(self.links)}") from None
        return np.asarray(link.entity_pose.to_transformation_matrix(), dtype=np.float64)

    def tcp_pose(self) -> np.ndarray:
        """4x4 world pose of the TCP frame (z approach, y closing axis)."""
        return self.link_pose(TCP_LINK)

    def finger_pad_centre(self) -> np.ndarray:
        """(3,) world midpoint of the two finger pads, measured on the collision meshes.

        Independent of ``tcp_offset``: the pads are the inner-face facets of the finger
        hulls (see :func:`pad_centre_in_link`), so this checks where the TCP should be.
        """
        if self._pad_centres is None:
            self._pad_centres = {n: pad_centre_in_link(self.assets.urdf, n) for n in FINGER_LINKS}
        pts = [self.link_pose(n) @ np.append(self._pad_centres[n], 1.0) for n in FINGER_LINKS]
        return (pts[0][:3] + pts[1][:3]) / 2.0


def pad_centre_in_link(urdf: str | os.PathLike[str], link_name: str, tol: float = 1e-3) -> np.ndarray:
    """(3,) centre of a finger's pad in its link frame (m), from its collision mesh.

    The pad is the inner face: the vertices within ``tol`` of the plane of the finger's
    vertex closest to the closing plane (smallest ``|y|`` in the link frame, where the
    finger joint moves the link along y); the centre of their bounding box is returned.
    """
    import trimesh

    urdf = Path(urdf)
    link = ET.parse(urdf).getroot().find(f"link[@name='{link_name}']")
    if link is None:
        raise ValueError(f"{urdf}: no link {link_name!r}")
    col = link.find("collision")
    if col is None or col.find("geometry/mesh") is None:
        raise ValueError(f"{urdf}: link {link_name!r} has no collision mesh")
    mesh = trimesh.load(urdf.parent / col.find("geometry/mesh").get("filename"), force="mesh")
    origin = col.find("origin")
    T = np.eye(4)
    if origin is not None:
        T[:3, :3] = trimesh.transformations.euler_matrix(
            *[float(v) for v in origin.get("rpy", "0 0 0").split()], axes="sxyz")[:3, :3]
        T[:3, 3] = [float(v) for v in origin.get("xyz", "0 0 0").split()]
    v = np.asarray(mesh.vertices) @ T[:3, :3].T + T[:3, 3]
    ay = np.abs(v[:, 1])
    face = v[ay <= ay.min() + tol]
    return (face.min(axis=0) + face.max(axis=0)) / 2.0


def load_panda(scene: Any, base_pose: np.ndarray | None = None, config: RobotConfig | None = None,
               assets: PandaAssets | None = None) -> PandaRobot:
    """Build the Panda in ``scene`` (physics-only or with a renderer) at its rest pose.

    ``base_pose`` (4x4 world) overrides ``config.base_pose``. In a physics-only scene
    (``sapien.Scene([sapien.physx.PhysxCpuSystem()])``) visual shapes are dropped and no
    camera is built; with a renderer both cameras are attached (``robot.cameras``).
    """
    config = config or RobotConfig()
    assets = assets or PandaAssets.ensure(config.tcp_offset)
    if not math.isclose(assets.tcp_offset, config.tcp_offset, abs_tol=1e-9):
        raise ValueError(f"assets were built for tcp_offset {assets.tcp_offset}, config has {config.tcp_offset}")
    T_base = config.base_pose if base_pose is None else np.asarray(base_pose, dtype=np.float64)
    if T_base.shape != (4, 4):
        raise ValueError(f"base_pose must be 4x4, got shape {T_base.shape}")
    render = scene_has_renderer(scene)

    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    loader.set_material(config.link_friction, config.link_friction, 0.0)
    for name in FINGER_LINKS:
        loader.set_link_material(name, config.finger_friction, config.finger_friction, config.finger_restitution)
        loader.set_link_patch_radius(name, config.finger_patch_radius)
        loader.set_link_min_patch_radius(name, config.finger_min_patch_radius)
    builders, actor_builders, _ = loader.parse(str(assets.urdf), str(assets.srdf))
    if len(builders) != 1 or actor_builders:
        raise RuntimeError(f"{assets.urdf}: expected exactly one articulation")
    builder = builders[0]
    if not render:
        for link_builder in builder.link_builders:
            link_builder.visual_records.clear()
    builder.set_initial_pose(_sapien_pose(T_base))
    articulation = builder.build(fix_root_link=True)
    articulation.set_name("panda")
    robot = PandaRobot(scene, articulation, config, assets, T_base)

    for j in robot.arm_joints:
        j.set_drive_properties(config.arm_stiffness, config.arm_damping, config.arm_force_limit)
        j.set_friction(config.joint_friction)
    for j in robot.finger_joints:
        j.set_drive_properties(config.gripper_stiffness, config.gripper_damping, config.gripper_force_limit)
        j.set_friction(config.joint_friction)
        j.set_limits(np.array([[0.0, FINGER_MAX]]))
    robot.reset()

    if render:
        _add_cameras(scene, robot)
    return robot


def _add_cameras(scene: Any, robot: PandaRobot) -> None:
    import sapien

    cfg = robot.config
    # Shoulder camera: fixed to the base, looking at the table.
    T_base_cv = look_at_opencv(cfg.shoulder_eye, cfg.shoulder_target)
    T_world_cv = robot.base_pose @ T_base_cv
    sc = cfg.shoulder_camera
    mount = sapien.Entity()
    mount.name = "shoulder_camera"
    cam = sapien.render.RenderCameraComponent(sc.width, sc.height)
    cam.set_fovy(sc.fovy, compute_x=True)
    cam.near, cam.far = sc.near, sc.far
    cam.name = "shoulder_camera"
    mount.add_component(cam)
    mount.set_pose(_sapien_pose(sapien_entity_from_opencv(T_world_cv)))
    scene.add_entity(mount)
    robot.cameras["shoulder"] = RobotCamera("shoulder", cam, sc)

    gc = cfg.gripper_camera
    T_hand_entity = sapien_entity_from_opencv(np.asarray(cfg.gripper_camera_pose, dtype=np.float64))
    cam = scene.add_mounted_camera("gripper_camera", robot.hand_link.entity, _sapien_pose(T_hand_entity),
                                   gc.width, gc.height, gc.fovy, gc.near, gc.far)
    robot.cameras["gripper"] = RobotCamera("gripper", cam, gc)
