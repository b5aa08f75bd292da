"""The planning scene of an attempt: a labelled cloud with normals where the target's points
are known (:class:`PlanningScene`), the target's geometry for the planner
(:class:`TargetGeometry`), the candidate filters on the cloud (:func:`foreign_between`,
:func:`sweep_collides`) and the cache of scaled collision meshes the planner attaches."""

from __future__ import annotations

import itertools
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from data.rotations import project_to_rotation
from grasp.antipodal import GraspCandidate
from grasp.gripper import PANDA_GRIPPER, GripperGeometry
from grasp.planner import GraspPlanner

TARGET_CLOUD = "target"
"""Planner cloud name of the target's points (ignored on the approach and the lift)."""
SCENE_CLOUD = "scene"
"""Planner cloud name of every other object's points."""


# ============================================================================ planning scene


@dataclass
class TargetGeometry:
    """What the planner attaches to the TCP once the target is held.

    Either ``mesh_path`` (an OBJ in the object's frame, metres) placed at ``T_world_object``,
    or a box of ``box_size`` (3,) m centred at ``T_world_object`` (axes its columns).
    """

    T_world_object: np.ndarray
    mesh_path: str | None = None
    box_size: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.T_world_object = np.asarray(self.T_world_object, dtype=np.float64)
        if (self.mesh_path is None) == (self.box_size is None):
            raise ValueError("TargetGeometry needs exactly one of mesh_path and box_size")

    def attach(self, planner: GraspPlanner, T_world_tcp: np.ndarray, qpos: np.ndarray,
               T_world_object: np.ndarray | None = None) -> None:
        """Attach to the TCP link at configuration ``qpos`` (9,), the TCP at ``T_world_tcp``."""
        T_obj = self.T_world_object if T_world_object is None else np.asarray(T_world_object, dtype=np.float64)
        T_tcp_obj = np.linalg.inv(T_world_tcp) @ T_obj
        # a rigid transform again (numerical noise would fail the planner's rotation check)
        T_tcp_obj[:3, :3] = project_to_rotation(T_tcp_obj[:3, :3])
        if self.mesh_path is not None:
            planner.attach_mesh(self.mesh_path, T_tcp_obj, qpos)
        else:
            planner.attach_box(np.asarray(self.box_size), T_tcp_obj, qpos)

    @classmethod
    def voxels_of(cls, points_world: np.ndarray, voxel: float) -> TargetGeometry:
        """A mesh of one ``voxel``-sized cube per point (N, 3) (world frame): the observed
        part of an object, as exact as the cloud (a box around a mug with its handle reaches
        into the neighbours when it is lifted). Written into a per-process temporary folder."""
        import trimesh

        p = np.asarray(points_world, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise ValueError(f"voxels_of needs (N>0, 3) points, got shape {p.shape}")
        cube = trimesh.creation.box(extents=(voxel, voxel, voxel))
        v = (cube.vertices[None] + p[:, None]).reshape(-1, 3)
        f = (cube.faces[None] + 8 * np.arange(len(p))[:, None, None]).reshape(-1, 3)
        path = Path(_mesh_dir()) / f"voxels-{next(_COUNTER):06d}.obj"
        trimesh.Trimesh(v, f, process=False).export(path)
        return cls(np.eye(4), mesh_path=str(path))

    @classmethod
    def box_around(cls, points_world: np.ndarray, R_world_box: np.ndarray | None = None,
                   min_size: float = 0.005) -> TargetGeometry:
        """The box around ``points_world`` (N, 3) with axes ``R_world_box`` (default: world axes)."""
        p = np.asarray(points_world, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise ValueError(f"box_around needs (N>0, 3) points, got shape {p.shape}")
        R = np.eye(3) if R_world_box is None else np.asarray(R_world_box, dtype=np.float64)
        local = p @ R
        lo, hi = local.min(0), local.max(0)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = R @ ((lo + hi) / 2)
        return cls(T, box_size=np.maximum(hi - lo, min_size))


@dataclass
class PlanningScene:
    """The planner's view of a scene: a voxelised cloud with normals and labels.

    ``points`` / ``normals`` (N, 3) world; ``labels`` (N,) int: instance ids of the world
    it came from, 0 the table, -1 unknown; ``target_id`` the target's label; ``table``
    the :class:`data.scene_spec.TableSpec` (a box obstacle for the planner);
    ``target_geometry`` what to attach once the target is held.
    """

    points: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    target_id: int
    table: Any
    target_geometry: TargetGeometry

    def __post_init__(self) -> None:
        n = len(self.points)
        if self.normals.shape != (n, 3) or self.labels.shape != (n,):
            raise ValueError(f"PlanningScene: points {self.points.shape}, normals {self.normals.shape} and "
                             f"labels {self.labels.shape} disagree")

    @property
    def target_mask(self) -> np.ndarray:
        return self.labels == self.target_id

    def target_alone(self) -> PlanningScene:
        """The same scene with only the target and the table."""
        keep = self.target_mask | (self.labels == 0)
        return PlanningScene(self.points[keep], self.normals[keep], self.labels[keep], self.target_id, self.table,
                             self.target_geometry)

    @property
    def obstacle_mask(self) -> np.ndarray:
        """Points of the other objects (the table is a box, unknown points stay obstacles)."""
        return (self.labels != self.target_id) & (self.labels != 0)

    def configure(self, planner: GraspPlanner, scene_resolution: float | None = None) -> None:
        """Give ``planner`` the table box and the two clouds (target, everything else);
        ``scene_resolution`` (m) overrides the octree voxel of the others' cloud."""
        t = self.table
        planner.set_table(top_z=t.top_z, size=t.size, thickness=t.thickness)
        target = self.points[self.target_mask]
        others = self.points[self.obstacle_mask]
        for name, pts, res in ((TARGET_CLOUD, target, None), (SCENE_CLOUD, others, scene_resolution)):
            if len(pts):
                planner.set_point_cloud(pts, name=name, resolution=res)
            else:
                planner.remove_point_cloud(name)


def foreign_between(candidate: GraspCandidate, points: np.ndarray,
                    gripper: GripperGeometry = PANDA_GRIPPER) -> bool:
    """Are any of ``points`` (N, 3; another object's) in the open gripper's closing region?"""
    T = candidate.pose_world
    q = (np.asarray(points) - T[:3, 3]) @ T[:3, :3]
    return bool(gripper.closing_region().contains(q).any())


def sweep_collides(candidate: GraspCandidate, points: np.ndarray, distance: float, margin: float,
                   gripper: GripperGeometry = PANDA_GRIPPER) -> bool:
    """Does the open gripper hit any of ``points`` (N, 3) on its way from ``distance`` m
    back along the approach to ``candidate.pose_world``? The end pose itself is the
    sampler's business; this sweeps the finger and palm boxes backwards along z."""
    T = candidate.pose_world
    q = (np.asarray(points) - T[:3, 3]) @ T[:3, :3]
    for box in gripper.solid_boxes():
        lo = box.lo - margin
        hi = box.hi + margin
        lo = np.array([lo[0], lo[1], lo[2] - distance])
        if np.any(np.all((q >= lo) & (q <= hi), axis=1)):
            return True
    return False


# ============================================================================ attached meshes


_MESH_DIR: tempfile.TemporaryDirectory | None = None
_MESHES: dict[tuple[str, tuple[float, float, float]], str] = {}
_COUNTER = itertools.count()


def _mesh_dir() -> str:
    """This process's temporary folder of attached meshes (removed at exit)."""
    global _MESH_DIR
    if _MESH_DIR is None:
        _MESH_DIR = tempfile.TemporaryDirectory(prefix="grasp-attached-")
    return _MESH_DIR.name


def scaled_collision_obj(model: Any, mesh_scale: np.ndarray) -> str:
    """Path of an OBJ holding ``model``'s convex collision parts (the geometry PhysX
    simulates) scaled by ``mesh_scale`` (3,), canonical frame; written once per process into
    a temporary folder. The planner attaches it, as one triangle mesh, once the object is
    held (a single convex hull would fill a mug's handle gap and touch the neighbours)."""
    import trimesh

    scale = tuple(round(float(s), 9) for s in np.asarray(mesh_scale).reshape(3))
    key = (str(model.path), scale)
    if key not in _MESHES:
        parts = [trimesh.Trimesh(m.vertices * np.asarray(scale), m.faces, process=False)
                 for m in model.collision_meshes()]
        path = Path(_mesh_dir()) / f"model-{len(_MESHES):05d}.obj"
        trimesh.util.concatenate(parts).export(path)
        _MESHES[key] = str(path)
    return _MESHES[key]
