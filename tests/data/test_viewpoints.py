import numpy as np
import pytest

from data.viewpoints import ViewpointConfig, camera_poses, interleave


def test_1201_views_on_the_quarter_ellipsoid_look_at_the_centre():
    cfg = ViewpointConfig()
    poses = camera_poses(cfg)
    assert poses.shape == (1201, 4, 4) and cfg.count == 1201
    target = np.asarray(cfg.target)
    a, b, c = cfg.semi_axes
    eyes = poses[:, :3, 3] - target
    np.testing.assert_allclose((eyes[:, 0] / a) ** 2 + (eyes[:, 1] / b) ** 2 + (eyes[:, 2] / c) ** 2, 1.0, atol=1e-9)
    assert (eyes[:, 2] > 0).all()  # upper half
    assert (eyes[:, 0] >= -1e-9).all()  # the half turn on the +x side, away from the robot
    dirs = (target - poses[:, :3, 3]) / np.linalg.norm(target - poses[:, :3, 3], axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", poses[:, :3, :3].transpose(0, 2, 1), dirs),
                               np.tile([0, 0, 1.0], (1201, 1)), atol=1e-9)
    np.testing.assert_allclose(poses[0, :3, 2], [0, 0, -1], atol=1e-12)  # top-down first


def test_interleave_keeps_top_down_and_spreads_evenly():
    idx = interleave(1201, 121)
    assert idx[0] == 0 and idx[-1] == 1200 and len(idx) == 121
    assert set(np.diff(idx)) == {10}
    with pytest.raises(ValueError):
        interleave(10, 11)
    with pytest.raises(ValueError, match="min_elevation"):
        ViewpointConfig(min_elevation_deg=50, max_elevation_deg=40)
