"""Rendering: labels agree with the geometry, frames are deterministic."""

import numpy as np
import pytest

from data.conventions import backproject, look_at_opencv, split_sRT, upright_pose
from data.render import RenderConfig, SceneRenderer
from data.scene_spec import PlacedObject, SceneSpec
from data.umeyama import umeyama_ransac
from data.viewpoints import camera_poses

pytestmark = pytest.mark.render


@pytest.fixture(scope="module")
def renderer(small_db, small_scene):
    return SceneRenderer(small_scene, small_db, RenderConfig(width=320, height=240))


@pytest.fixture(scope="module")
def frames(renderer):
    poses = camera_poses()
    return [renderer.render_frame(poses[v], f"{v:04d}") for v in (0, 300, 905)]


def test_backprojected_depth_lies_inside_each_instance_box(frames):
    for f in frames:
        xyz = backproject(f.depth, f.intrinsics)
        assert f.instances, "every view of the scene sees objects"
        for inst in f.instances:
            sel = f.mask == inst.instance_id
            pts = xyz[sel]
            R, t, s = split_sRT(inst.sRT)
            canon = (pts - t) @ R / s  # normalised canonical frame
            half = inst.scales / 2
            outside = np.maximum(np.abs(canon) - half, 0).max(axis=1) * s  # metres
            assert (outside <= 0.002).mean() >= 0.99, (f.frame_id, inst.instance_id, outside.max())


def test_coord_map_and_depth_recover_the_pose_with_umeyama(frames):
    for f in frames:
        xyz = backproject(f.depth, f.intrinsics)
        for inst in f.instances:
            sel = (f.mask == inst.instance_id) & (f.depth > 0)
            if sel.sum() < 200:
                continue
            fit = umeyama_ransac(f.coord[sel].astype(np.float64), xyz[sel].astype(np.float64), generator=0).transform
            R, t, s = split_sRT(inst.sRT)
            angle = np.degrees(np.arccos(np.clip((np.trace(fit.R @ R.T) - 1) / 2, -1, 1)))
            assert angle < 1.0
            assert np.linalg.norm(fit.t - t) < 0.001
            assert fit.s == pytest.approx(s, rel=0.01)


def test_mask_and_depth_are_consistent(frames):
    for f in frames:
        assert ((f.mask > 0) <= (f.depth > 0)).all()  # every object pixel has depth
        ids = set(np.unique(f.mask)) - {0}
        assert ids == {i.instance_id for i in f.instances}


def test_same_seed_gives_identical_frames(small_db, small_scene, frames):
    again = SceneRenderer(small_scene, small_db, RenderConfig(width=320, height=240))
    g = again.render_frame(camera_poses()[300], "0300")
    f = frames[1]
    np.testing.assert_array_equal(g.rgb, f.rgb)
    np.testing.assert_array_equal(g.depth, f.depth)
    np.testing.assert_array_equal(g.mask, f.mask)


def test_mug_handle_visibility_follows_the_view(small_db):
    mug = small_db.models(category="mug")[0]
    z = mug.extents[1] / 2
    cam_pose = camera_poses()[0]  # top-down: the handle (canonical +x) is always seen
    cfg = RenderConfig(width=320, height=240)
    spec = SceneSpec("mug", objects=[PlacedObject.from_pose("mug", mug.model_id, upright_pose(0, 0, z, 0.0))], seed=1)
    top = SceneRenderer(spec, small_db, cfg).render_frame(cam_pose)
    assert top.instances[0].handle_visible
    # A side camera on world -x looking at +x: a handle along world +x hides behind the body.
    side = look_at_opencv([-0.6, 0.0, z], [0.0, 0.0, z])
    r = SceneRenderer(spec, small_db, cfg)
    hidden = r.render_frame(side)
    assert not hidden.instances[0].handle_visible
    # Turn the mug by 90 degrees: the handle points sideways and is seen in profile.
    spec2 = SceneSpec("mug", objects=[PlacedObject.from_pose("mug", mug.model_id, upright_pose(0, 0, z, np.pi / 2))], seed=1)
    shown = SceneRenderer(spec2, small_db, cfg).render_frame(side)
    assert shown.instances[0].handle_visible
