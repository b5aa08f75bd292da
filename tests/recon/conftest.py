"""A rendered scene folder for the reconstruction tests.

``small_scene`` (5-7 objects from ``small_db``) rendered at 320x240 from the top-down view
and one oblique view, with SimKinect depth, written like a generated dataset's scene
folder (frames + ``scene.json``). Cheaper than ``tiny_dataset`` (one scene, two views), with
enough pixels per object for matching.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

VIEWS = (0, 500)


@pytest.fixture(scope="session")
def recon_scene_dir(tmp_path_factory, small_db, small_scene):
    from data.nocs_format import write_frame
    from data.render import RenderConfig, SceneRenderer
    from data.simkinect import add_kinect_noise
    from data.viewpoints import camera_poses

    folder = tmp_path_factory.mktemp("recon_scene") / small_scene.scene_id
    poses = camera_poses()
    renderer = SceneRenderer(small_scene, small_db, RenderConfig(width=320, height=240))
    for v in VIEWS:
        frame = renderer.render_frame(poses[v], f"{v:04d}", info={"view": v})
        rng = np.random.default_rng([7, v])
        frame.depth_noisy = add_kinect_noise(frame.depth, rng, focal_baseline=float(frame.intrinsics[0, 0]) * 0.075)
        write_frame(folder, frame.frame_id, frame)
    del renderer
    small_scene.save(folder / "scene.json")
    return folder



class SurfaceDistance:
    """Mean symmetric distance (mm) between the visual surfaces of two models, each scaled
    per canonical axis by its (3,) factor: ``surface.mm(model_a, scale_a, model_b, scale_b)``.

    Exact point-to-mesh distances (trimesh) from 1000 surface samples of each side, so it is
    independent of the matcher's samples and does not carry their spacing (two sample sets of
    the same surface read about 1.5 mm apart as a point-to-point Chamfer). Cached per pair.

    ``tolerance_mm``: two rescaled models closer than this are the same shape as far as
    matching can tell. The procedural beverage cans differ only in neck and base details
    (0.1-0.6 mm apart once rescaled to one box), so under 3-DoF rescaling which can model
    wins is not well-posed; distinct bottles, bowls and mugs of the small database are
    1.3 mm or more apart, so for them this still pins the model down.
    """

    tolerance_mm = 0.5

    def __init__(self) -> None:
        self._cache: dict[tuple, float] = {}

    def mm(self, a, scale_a, b, scale_b) -> float:
        sa, sb = np.asarray(scale_a, dtype=np.float64), np.asarray(scale_b, dtype=np.float64)
        key = (str(a.path), tuple(np.round(sa, 9)), str(b.path), tuple(np.round(sb, 9)))
        if key not in self._cache:
            d = 0.5 * (self._one_way(a, sa, b, sb).mean() + self._one_way(b, sb, a, sa).mean())
            self._cache[key] = 1000.0 * float(d)
        return self._cache[key]

    @staticmethod
    def _one_way(src, src_scale, dst, dst_scale) -> np.ndarray:
        import trimesh

        mesh = dst.visual_mesh().copy()
        mesh.apply_transform(np.diag([*dst_scale, 1.0]))
        return trimesh.proximity.closest_point(mesh, src.surface_points(1000)[0] * src_scale)[1]


@pytest.fixture(scope="session")
def surface():
    """A shared :class:`SurfaceDistance`."""
    return SurfaceDistance()


@pytest.fixture
def closer_than():
    """``closer_than(scene, db, gap)``: ``scene`` with its second object moved toward the
    first, in the table plane, until their collision hulls are closer than ``gap`` (m)
    without touching."""
    from recon.collision import penetration_depth, pose_hulls

    def move(scene, db, gap):
        objs = list(scene.objects)
        a, b = objs[0], objs[1]
        ha = pose_hulls(db.get(a.category, a.model_id), a)
        d = np.subtract(b.position, a.position)
        d[2] = 0
        d /= np.linalg.norm(d)
        for step in np.arange(0.0005, 0.2, 0.0005):
            moved = replace(b, position=tuple(np.asarray(b.position) - step * d))
            hb = pose_hulls(db.get(b.category, b.model_id), moved)
            if penetration_depth(ha, hb, clearance=gap) > 0:
                assert penetration_depth(ha, hb) == 0.0, "stepped into contact: use a finer step"
                objs[1] = moved
                return replace(scene, objects=objs)
        raise AssertionError(f"could not bring the pair closer than {gap} m")

    return move
