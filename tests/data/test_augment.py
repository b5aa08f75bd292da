import math

import numpy as np
import pytest

from data.augment import AugmentConfig, augment_frame, camera_elevation_deg, jitter_colour, roll_frame
from data.conventions import look_at_opencv
from data.nocs_format import Frame, InstanceLabel


def project(p, K):
    """(N, 2) pixel coordinates of camera-frame points (N, 3)."""
    uvw = p @ K.T
    return uvw[:, :2] / uvw[:, 2:]


def frame_with_a_marker(h=120, w=160):
    """A frame whose instance 1 is a 3x3 pixel patch at a known 3D point of the camera frame."""
    K = np.array([[150.0, 0, w / 2 - 0.5], [0, 140.0, h / 2 - 0.5], [0, 0, 1]])
    p = np.array([0.12, -0.05, 0.8])
    u, v = project(p[None], K)[0]
    depth = np.full((h, w), 1.0, np.float32)
    mask = np.zeros((h, w), np.int32)
    ui, vi = int(round(u)), int(round(v))
    mask[vi - 1:vi + 2, ui - 1:ui + 2] = 1
    depth[mask == 1] = 0.8
    rgb = np.full((h, w, 3), 100, np.uint8)
    sRT = np.eye(4)
    sRT[:3, 3] = p
    inst = InstanceLabel(1, 6, "m", sRT, np.array([0.5, 0.5, 0.7]))
    pose = look_at_opencv(np.array([0.0, 0.0, 1.0]), np.zeros(3))
    return Frame(rgb=rgb, depth=depth, mask=mask, intrinsics=K, instances=[inst], camera_pose=pose), K


@pytest.mark.parametrize("angle_deg", [30.0, -100.0, 180.0])
def test_roll_moves_pixels_and_labels_together(angle_deg):
    frame, K = frame_with_a_marker()
    rolled = roll_frame(frame, math.radians(angle_deg))
    t = rolled.instances[0].sRT[:3, 3]
    assert np.linalg.norm(t) == pytest.approx(np.linalg.norm(frame.instances[0].sRT[:3, 3]))
    assert t[2] == pytest.approx(0.8)  # depth along the optical axis does not change
    u, v = project(t[None], K)[0]
    vs, us = np.nonzero(rolled.mask == 1)
    assert len(us) >= 4 and abs(us.mean() - u) < 1.0 and abs(vs.mean() - v) < 1.0
    assert np.all(rolled.depth[rolled.mask == 1] == pytest.approx(0.8))
    # the world does not move: camera pose times label is the same world pose
    world_before = frame.camera_pose @ frame.instances[0].sRT
    world_after = rolled.camera_pose @ rolled.instances[0].sRT
    np.testing.assert_allclose(world_after, world_before, atol=1e-9)


def test_elevation_and_when_full_roll_applies():
    frame, _ = frame_with_a_marker()
    assert camera_elevation_deg(frame.camera_pose) == pytest.approx(90.0, abs=1e-6)
    side = look_at_opencv(np.array([1.0, 0.0, 1.0]), np.zeros(3))
    assert camera_elevation_deg(side) == pytest.approx(45.0)
    assert camera_elevation_deg(None) is None
    cfg = AugmentConfig(roll_deg=0.0, full_roll_elevation_deg=85.0)
    angles = []
    for seed in range(20):
        out = augment_frame(frame, cfg, np.random.default_rng(seed))
        R = out.camera_pose[:3, :3].T @ frame.camera_pose[:3, :3]
        angles.append(math.degrees(math.atan2(R[1, 0], R[0, 0])))
    assert max(np.abs(angles)) > 90  # top-down frames turn all the way round
    tilted = Frame(**{**frame.__dict__, "camera_pose": side})
    assert augment_frame(tilted, cfg, np.random.default_rng(0)) is tilted  # nothing to do there
    assert augment_frame(frame, AugmentConfig(), np.random.default_rng(0)) is frame


def test_colour_jitter_stays_in_range_and_changes_the_image():
    rgb = np.random.default_rng(0).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    out = jitter_colour(rgb, 0.4, np.random.default_rng(1))
    assert out.dtype == np.uint8 and out.shape == rgb.shape and not np.array_equal(out, rgb)
    assert np.array_equal(jitter_colour(rgb, 0.0, np.random.default_rng(1)), rgb)
    with pytest.raises(ValueError, match="colour"):
        AugmentConfig(colour=1.5)


def test_ordinary_views_stop_rolling_after_roll_epochs():
    frame, _ = frame_with_a_marker()
    side = look_at_opencv(np.array([1.0, 0.0, 1.0]), np.zeros(3))
    tilted = Frame(**{**frame.__dict__, "camera_pose": side})
    cfg = AugmentConfig(roll_deg=30.0, roll_epochs=2)
    assert augment_frame(tilted, cfg, np.random.default_rng(0), epoch=1) is not tilted
    assert augment_frame(tilted, cfg, np.random.default_rng(0), epoch=2) is tilted
    top = AugmentConfig(roll_deg=30.0, roll_epochs=2, full_roll_elevation_deg=85.0)
    assert augment_frame(frame, top, np.random.default_rng(0), epoch=5) is not frame  # top-down views keep turning
