"""A rendered scene folder for the reconstruction tests.

``small_scene`` (5-7 objects from ``small_db``) rendered at 320x240 from the top-down view
and one oblique view, with SimKinect depth, written like a generated dataset's scene
folder (frames + ``scene.json``). Cheaper than ``tiny_dataset`` (one scene, two views), with
enough pixels per object for matching.
"""

from __future__ import annotations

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
