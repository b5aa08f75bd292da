import math

import numpy as np
import pytest

from data import conventions as c


def random_rotation(rng):
    q = rng.normal(size=4)
    return c.matrix_from_quat_wxyz(q / np.linalg.norm(q))


def test_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        R = random_rotation(rng)
        q = c.quat_wxyz_from_matrix(R)
        assert q[0] >= 0
        np.testing.assert_allclose(c.matrix_from_quat_wxyz(q), R, atol=1e-12)


def test_upright_maps_canonical_y_to_world_z():
    T = c.upright_pose(0.1, -0.2, 0.3, yaw=1.1)
    np.testing.assert_allclose(T[:3, :3] @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    assert c.tilt_deg(T[:3, :3]) == pytest.approx(0.0, abs=1e-9)
    tilted = c.rot_x(math.radians(20)) @ T[:3, :3]
    assert c.tilt_deg(tilted) == pytest.approx(20.0, abs=1e-9)


def test_sapien_opencv_camera_conversion():
    # A SAPIEN camera entity at the origin looks along world +x with z up: in OpenCV terms
    # its optical axis (z) is world +x, image right (x) is world -y, image down (y) world -z.
    T = c.opencv_from_sapien_entity(np.eye(4))
    np.testing.assert_allclose(T[:3, 2], [1, 0, 0])
    np.testing.assert_allclose(T[:3, 0], [0, -1, 0])
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1])
    rng = np.random.default_rng(1)
    E = np.eye(4)
    E[:3, :3], E[:3, 3] = random_rotation(rng), rng.normal(size=3)
    np.testing.assert_allclose(c.sapien_entity_from_opencv(c.opencv_from_sapien_entity(E)), E, atol=1e-12)


def test_look_at_points_the_optical_axis_at_the_target():
    eye, target = np.array([0.5, -0.3, 0.8]), np.array([0.0, 0.0, 0.05])
    T = c.look_at_opencv(eye, target)
    z = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(T[:3, 2], z, atol=1e-12)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    assert T[:3, 1] @ [0, 0, 1] < 0  # image down points toward world down
    top = c.look_at_opencv([0, 0, 1], [0, 0, 0])
    np.testing.assert_allclose(-top[:3, 1], [1, 0, 0], atol=1e-12)  # image up = world +x
    with pytest.raises(ValueError, match="coincide"):
        c.look_at_opencv(eye, eye)


def test_nine_dof_box_corners_and_split():
    rng = np.random.default_rng(2)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = random_rotation(rng), [0.1, 0.2, 0.9]
    extents = np.array([0.08, 0.2, 0.05])
    sRT, scales = c.nine_dof_from_metric(T, extents, scale=1.5)
    assert np.linalg.norm(scales) == pytest.approx(1.0)
    R, t, s = c.split_sRT(sRT)
    assert s == pytest.approx(np.linalg.norm(extents * 1.5))
    np.testing.assert_allclose(s * scales, extents * 1.5)
    corners = (sRT[:3, :3] @ c.box_corners(scales).T).T + sRT[:3, 3]
    local = (corners - T[:3, 3]) @ T[:3, :3]
    np.testing.assert_allclose(np.abs(local), np.tile(extents * 1.5 / 2, (8, 1)), atol=1e-12)
    np.testing.assert_allclose(np.sign(local), c.NOCS_CORNER_SIGNS)
    with pytest.raises(ValueError, match="proper similarity"):
        c.split_sRT(np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="positive"):
        c.nine_dof_from_metric(T, np.zeros(3))


def test_coord_encoding_round_trips_through_nocs_decoding():
    rng = np.random.default_rng(3)
    coords = rng.uniform(-0.5, 0.5, size=(20, 30, 3))
    valid = rng.random((20, 30)) > 0.2
    img = c.encode_nocs_coord_bgr(coords, valid)
    # NOCS's own decoding, written out: BGR -> RGB, /255, z = 1 - z, minus 0.5.
    rgb = img[:, :, (2, 1, 0)].astype(np.float64) / 255
    rgb[:, :, 2] = 1 - rgb[:, :, 2]
    decoded = rgb - 0.5
    np.testing.assert_allclose(decoded[valid], coords[valid], atol=0.5 / 255 + 1e-9)
    np.testing.assert_allclose(c.decode_nocs_coord_bgr(img), decoded, atol=1e-6)
    assert (img[~valid] == 0).all()


def test_category_lookup_and_symmetry():
    assert c.category_id("mug") == 6 and c.category_name(4) == "can"
    with pytest.raises(ValueError, match="unknown category 'cup'"):
        c.category_id("cup")
    with pytest.raises(ValueError, match="unknown class id"):
        c.category_name(9)
    assert c.is_symmetric(1) and c.is_symmetric(2) and c.is_symmetric(4)
    assert c.is_symmetric(6, handle_visible=False) and not c.is_symmetric(6, handle_visible=True)
    assert not c.is_symmetric(3)


def test_backproject_and_intrinsics():
    K = c.intrinsics_from_fovy(640, 480, math.radians(45))
    assert K[0, 2] == 319.5 and K[1, 2] == 239.5
    depth = np.full((480, 640), 2.0, dtype=np.float32)
    xyz = c.backproject(depth, K)
    np.testing.assert_allclose(xyz[239, 319], [-0.5 / K[0, 0] * 2, -0.5 / K[1, 1] * 2, 2.0], rtol=1e-5)
    # the image edge is at half the field of view
    assert math.degrees(math.atan2(-xyz[0, 320, 1] + (0.5 * 2 / K[1, 1]), 2.0)) == pytest.approx(22.5, abs=0.1)
