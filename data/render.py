"""SAPIEN RGB-D rendering of a scene with per-scene randomised appearance and NOCS labels.

The same code renders on the CPU (Mesa lavapipe, set up by
:func:`data.conventions.configure_cpu_vulkan`) and on a GPU.

Randomizations (per scene, from the scene's seed)
-------------------------------------------------
* ambient light level and tint; one shadow-casting directional light (direction,
  intensity, colour temperature) and up to two point lights;
* table colour (wood, white, grey, dark tones) and floor colour;
* every object's material: hue / brightness jitter of the model's base colour, roughness
  and metallic jitter, so that colour alone does not give the category away.

Labels per view
---------------
Depth from SAPIEN's 'Position' picture (metres, OpenGL camera -z), instance mask from the
actor channel of 'Segmentation', the NOCS coordinate map from the observed points mapped
by the inverse of each instance's ``sRT``, and a mug's ``handle_visible`` from the number
of pixels of its handle render shape (:attr:`RenderConfig.handle_min_pixels`, scaled
with the image area relative to 640x480).
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import sapien

from data.conventions import (
    MUG_CLASS_ID,
    category_id,
    intrinsics_from_fovy,
    nine_dof_from_metric,
    sapien_entity_from_opencv,
)
from data.nocs_format import Frame, InstanceLabel
from data.scene_spec import SceneSpec
from data.sim import PhysicsConfig, SimScene, build_scene

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from data.objects.model import Material, VisualPart

# OpenGL camera (x right, y up, z backward) to OpenCV camera (x right, y down, z forward).
_CV_FROM_GL = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class RenderConfig:
    """Camera and labelling settings (pixels, degrees, metres)."""

    width: int = 640
    height: int = 480
    fovy_deg: float = 45.0
    near: float = 0.02
    far: float = 5.0
    randomize: bool = True
    shadows: bool = True
    handle_min_pixels: int = 30
    min_visible_pixels: int = 1
    floor_below_table_m: float = 0.75

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise ValueError(f"RenderConfig: image must be at least 8x8, got {self.width}x{self.height}")
        if not 0 < self.fovy_deg < 180:
            raise ValueError(f"RenderConfig: fovy_deg must be in (0, 180), got {self.fovy_deg}")

    @property
    def fovy(self) -> float:
        """Vertical field of view in radians."""
        return math.radians(self.fovy_deg)

    @property
    def intrinsics(self) -> np.ndarray:
        """3x3 OpenCV intrinsics of the rendered images."""
        return intrinsics_from_fovy(self.width, self.height, self.fovy)


@dataclass(frozen=True)
class Appearance:
    """One scene's sampled lighting and colours (linear RGB)."""

    ambient: tuple[float, float, float]
    sun_direction: tuple[float, float, float]
    sun_color: tuple[float, float, float]
    point_lights: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...]
    table_color: tuple[float, float, float, float]
    floor_color: tuple[float, float, float, float]
    material_seed: int

    @classmethod
    def sample(cls, seed: int, randomize: bool = True) -> Appearance:
        rng = np.random.default_rng([seed, 7919])
        if not randomize:
            return cls((0.4, 0.4, 0.4), (0.3, 0.2, -1.0), (1.0, 1.0, 1.0), (), (0.55, 0.42, 0.3, 1.0),
                       (0.3, 0.3, 0.3, 1.0), seed)
        amb = rng.uniform(0.15, 0.45) * (1 + rng.uniform(-0.08, 0.08, 3))
        el, az = rng.uniform(math.radians(35), math.radians(85)), rng.uniform(0, 2 * math.pi)
        sun_dir = (-math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az), -math.sin(el))
        warm = rng.uniform(-0.1, 0.1)
        sun = rng.uniform(0.6, 1.6) * np.array([1 + warm, 1.0, 1 - warm])
        points = []
        for _ in range(int(rng.integers(0, 3))):
            pos = (rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(0.6, 1.5))
            points.append((pos, tuple(float(c) for c in rng.uniform(0.2, 1.0) * np.ones(3))))
        palettes = [  # wood, white, light grey, dark grey, blue-grey (HSV ranges)
            ((0.05, 0.10), (0.35, 0.7), (0.25, 0.65)),
            ((0.0, 1.0), (0.0, 0.06), (0.75, 0.95)),
            ((0.0, 1.0), (0.0, 0.05), (0.45, 0.7)),
            ((0.0, 1.0), (0.0, 0.08), (0.08, 0.25)),
            ((0.55, 0.65), (0.1, 0.3), (0.3, 0.6)),
        ]
        table = _hsv(rng, palettes[int(rng.integers(len(palettes)))])
        floor = _hsv(rng, palettes[int(rng.integers(len(palettes)))])
        return cls(tuple(float(a) for a in amb), sun_dir, tuple(float(c) for c in sun), tuple(points),
                   table, floor, int(rng.integers(2**31)))

    def material_for(self, instance_id: int):
        """A function ``part -> Material`` jittering each visual part of one instance."""
        rng = np.random.default_rng([self.material_seed, instance_id])
        dh, dv = rng.uniform(-0.06, 0.06), rng.uniform(0.75, 1.25)
        droughness, dmetal = rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1)

        def override(part: VisualPart) -> Material:
            m = part.material
            r, g, b, a = m.base_color
            h, s, v = colorsys.rgb_to_hsv(min(r, 1.0), min(g, 1.0), min(b, 1.0))
            r2, g2, b2 = colorsys.hsv_to_rgb((h + dh) % 1.0, s, min(v * dv, 1.0))
            return replace(m, base_color=(r2, g2, b2, a), roughness=float(np.clip(m.roughness + droughness, 0.05, 1.0)),
                           metallic=float(np.clip(m.metallic + dmetal, 0.0, 1.0)))

        return override


def _hsv(rng: np.random.Generator, ranges) -> tuple[float, float, float, float]:
    h, s, v = (rng.uniform(*r) for r in ranges)
    return (*colorsys.hsv_to_rgb(h, s, v), 1.0)


@dataclass
class RenderedView:
    """Raw outputs of one view: rgb uint8 (H, W, 3), depth float32 metres, instance ids
    int32 (0 background), handle pixel mask bool, camera points (H, W, 3) OpenCV metres."""

    rgb: np.ndarray
    depth: np.ndarray
    instance_mask: np.ndarray
    handle_mask: np.ndarray
    points: np.ndarray


class SceneRenderer:
    """Renders views of one scene; build once per scene, then call :meth:`render_frame`."""

    def __init__(self, spec: SceneSpec, db: ObjectDatabase, cfg: RenderConfig = RenderConfig(),
                 physics: PhysicsConfig = PhysicsConfig()) -> None:
        self.spec, self.cfg = spec, cfg
        self.appearance = Appearance.sample(spec.seed if spec.seed is not None else 0, cfg.randomize)
        self.sim = self._build(db, physics)
        self.camera = self.sim.scene.add_camera("camera", cfg.width, cfg.height, cfg.fovy, cfg.near, cfg.far)
        K = cfg.intrinsics
        # Pin SAPIEN's intrinsics to ours so that no convention drifts between the two.
        self.camera.set_focal_lengths(float(K[0, 0]), float(K[1, 1]))
        self.camera.set_principal_point(float(K[0, 2] + 0.5), float(K[1, 2] + 0.5))
        self._entity_lut = self._lookup(self.sim.entity_to_instance)
        self._handle_ids = self._handle_shape_ids()

    def _build(self, db: ObjectDatabase, physics: PhysicsConfig) -> SimScene:
        app = self.appearance
        spec = replace(self.spec, table=replace(self.spec.table, color=app.table_color))
        sim = build_scene(spec, db, render=True, physics=physics,
                          material_override=lambda instance_id, part: app.material_for(instance_id)(part))
        self._add_lights(sim.scene)
        self._add_floor(sim.scene)
        return sim

    def _add_lights(self, scene: sapien.Scene) -> None:
        app = self.appearance
        scene.set_ambient_light(list(app.ambient))
        scene.add_directional_light(list(app.sun_direction), list(app.sun_color), shadow=self.cfg.shadows,
                                    position=[0, 0, 2], shadow_scale=1.5, shadow_map_size=1024)
        for pos, color in app.point_lights:
            scene.add_point_light(list(pos), list(color), shadow=False)

    def _add_floor(self, scene: sapien.Scene) -> None:
        b = scene.create_actor_builder()
        z = self.spec.table.top_z - self.cfg.floor_below_table_m
        b.add_plane_visual(sapien.Pose([0, 0, z], [0.7071068, 0, -0.7071068, 0]), [10, 10, 10],
                           sapien.render.RenderMaterial(base_color=list(self.appearance.floor_color), roughness=0.9))
        b.build_static(name="floor")

    @staticmethod
    def _lookup(mapping: dict[int, int]) -> np.ndarray:
        lut = np.zeros(max(mapping, default=0) + 1, dtype=np.int32)
        for k, v in mapping.items():
            lut[k] = v
        return lut

    def _handle_shape_ids(self) -> np.ndarray:
        ids = []
        for entity in self.sim.objects.values():
            rb = entity.find_component_by_type(sapien.render.RenderBodyComponent)
            ids += [s.per_scene_id for s in rb.render_shapes if s.name == "handle"]
        return np.asarray(ids, dtype=np.uint32)

    # ------------------------------------------------------------------ views
    def render_view(self, T_world_from_cv: np.ndarray) -> RenderedView:
        """Render one view from a camera at ``T_world_from_cv`` (4x4)."""
        self.camera.entity.set_pose(sapien.Pose(sapien_entity_from_opencv(T_world_from_cv)))
        self.sim.scene.update_render()
        self.camera.take_picture()
        color = self.camera.get_picture("Color")
        pos = self.camera.get_picture("Position")
        seg = self.camera.get_picture("Segmentation")
        rgb = np.clip(color[..., :3] * 255.0 + 0.5, 0, 255).astype(np.uint8)
        hit = pos[..., 3] < 1.0
        points = (pos[..., :3] @ _CV_FROM_GL.T.astype(np.float32)).astype(np.float32)
        points[~hit] = 0
        depth = np.where(hit, points[..., 2], 0.0).astype(np.float32)
        actor = seg[..., 1]
        inst = np.where(actor < len(self._entity_lut), self._entity_lut[np.minimum(actor, len(self._entity_lut) - 1)], 0)
        inst = np.where(hit, inst, 0).astype(np.int32)
        handle = np.isin(seg[..., 0], self._handle_ids) & (inst > 0)
        return RenderedView(rgb, depth, inst, handle, points)

    def render_frame(self, T_world_from_cv: np.ndarray, frame_id: str = "", info: dict | None = None) -> Frame:
        """A labelled :class:`~data.nocs_format.Frame` of one view."""
        view = self.render_view(T_world_from_cv)
        K = self.cfg.intrinsics
        T_cv_from_world = np.linalg.inv(T_world_from_cv)
        coord = np.zeros(view.points.shape, dtype=np.float32)
        instances = []
        area_scale = (self.cfg.width * self.cfg.height) / (640 * 480)
        handle_min = max(1, int(round(self.cfg.handle_min_pixels * area_scale)))
        counts = np.bincount(view.instance_mask.ravel(), minlength=max(self.sim.objects, default=0) + 1)
        for obj in self.spec.objects:
            n_vis = int(counts[obj.instance_id]) if obj.instance_id < len(counts) else 0
            if n_vis < self.cfg.min_visible_pixels:
                continue
            model = self.sim.models[obj.instance_id]
            T_cam_obj = T_cv_from_world @ obj.pose
            sRT, scales = nine_dof_from_metric(T_cam_obj, np.asarray(model.extents) * obj.mesh_scale)
            sel = view.instance_mask == obj.instance_id
            R, t, s = T_cam_obj[:3, :3], T_cam_obj[:3, 3], sRT[0, :3] @ sRT[0, :3]
            diag = float(np.sqrt(s))
            coord[sel] = ((view.points[sel] - t) @ R) / diag
            cls = category_id(obj.category)
            handle_visible = True
            if cls == MUG_CLASS_ID:
                handle_visible = int((view.handle_mask & sel).sum()) >= handle_min
            instances.append(InstanceLabel(obj.instance_id, cls, obj.model_id, sRT, scales, handle_visible, n_vis))
        frame_info = {"scene_id": self.spec.scene_id, **(info or {})}
        return Frame(rgb=view.rgb, depth=view.depth, mask=view.instance_mask, coord=coord, intrinsics=K,
                     camera_pose=np.asarray(T_world_from_cv, dtype=np.float64), instances=instances,
                     frame_id=frame_id, info=frame_info)
