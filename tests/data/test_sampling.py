import numpy as np
import pytest

from data.conventions import backproject
from data.sampling import InputConfig, normals_from_xyz, prepare_inputs, resize_intrinsics, sample_pixels


def plane_depth(h, w, K, normal, d):
    """Depth of the plane n.p = d seen by a pinhole camera."""
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((h, w))], -1)
    return (d / (rays @ normal)).astype(np.float32)


def test_normals_of_a_tilted_plane_point_to_the_camera():
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    n = np.array([0.3, -0.2, -1.0])
    n /= np.linalg.norm(n)
    depth = plane_depth(48, 64, K, n, -1.0)
    xyz = backproject(depth, K)
    normals = normals_from_xyz(xyz, depth > 0)
    np.testing.assert_allclose(normals.reshape(-1, 3), np.tile(n, (48 * 64, 1)), atol=1e-4)


def test_prepare_inputs_shapes_and_consistency():
    rng = np.random.default_rng(0)
    h, w = 48, 64
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    depth = np.full((h, w), 0.9, np.float32)
    depth[:5] = 0  # invalid rows
    rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    mask = np.zeros((h, w), np.int32)
    mask[20:30, 20:30] = 3
    cfg = InputConfig(image_size=(32, 24), n_points=100)
    out = prepare_inputs(rgb, depth, K, cfg, rng, label_maps=(mask,))
    assert out["rgb"].shape == (3, 24, 32) and out["xyz_map"].shape == (3, 24, 32)
    assert out["cloud"].shape == (100, 9) and out["choose"].shape == (100,)
    assert len(set(out["choose"].tolist())) == 100  # no repetition when enough pixels
    # every point is the xyz-map value at its pixel, with the pixel's colour
    xyz = out["xyz_map"].reshape(3, -1).T
    np.testing.assert_allclose(out["cloud"][:, :3], xyz[out["choose"]])
    np.testing.assert_allclose(out["cloud"][:, 3:6], out["rgb"].reshape(3, -1).T[out["choose"]])
    assert (out["cloud"][:, 2] == pytest.approx(0.9))
    # the resized intrinsics back-project the pixel to the right ray
    K2 = out["intrinsics"]
    np.testing.assert_allclose(K2, resize_intrinsics(K, 0.5, 0.5), rtol=1e-6)
    assert out["label_maps"][0].shape == (100,)
    v, u = np.divmod(out["choose"], 32)
    np.testing.assert_allclose(out["cloud"][:, 0], (u - K2[0, 2]) / K2[0, 0] * 0.9, rtol=1e-5, atol=1e-6)


def test_too_few_pixels_repeat_and_empty_depth_raises():
    rng = np.random.default_rng(1)
    valid = np.zeros((10, 10), bool)
    valid[2, 3] = valid[5, 5] = True
    idx = sample_pixels(valid, 8, rng)
    assert set(idx.tolist()) == {23, 55}
    with pytest.raises(ValueError, match="empty depth"):
        sample_pixels(np.zeros((4, 4), bool), 8, rng)
    K = np.eye(3)
    with pytest.raises(ValueError, match="rgb must be uint8"):
        prepare_inputs(np.zeros((4, 4, 3)), np.ones((4, 4)), K, InputConfig((8, 8), 4), rng)
    with pytest.raises(ValueError, match="matching rgb"):
        prepare_inputs(np.zeros((4, 4, 3), np.uint8), np.ones((4, 5)), K, InputConfig((8, 8), 4), rng)
    with pytest.raises(ValueError, match="positive focal"):
        prepare_inputs(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4)), np.zeros((3, 3)), InputConfig((8, 8), 4), rng)


def tabletop_depth(h=96, w=128):
    """A tilted table plane with a 6 cm tall box standing on it (seen from 0.9 m), and its mask."""
    K = np.array([[110.0, 0, w / 2 - 0.5], [0, 110.0, h / 2 - 0.5], [0, 0, 1]])
    n = np.array([0.0, -0.5, -1.0])
    n /= np.linalg.norm(n)
    depth = plane_depth(h, w, K, n, -0.9)
    box = np.zeros((h, w), bool)
    box[40:52, 60:72] = True
    depth[box] -= 0.06 / abs(n[2])  # its top, 6 cm above the table along the viewing direction
    return depth, K, box, n


def test_dominant_plane_is_the_table_oriented_toward_the_camera():
    from data.sampling import fit_dominant_plane

    depth, K, box, n_true = tabletop_depth()
    xyz = backproject(depth, K)
    plane = fit_dominant_plane(xyz[depth > 0], np.random.default_rng(0))
    assert plane is not None
    n, d = plane
    assert d > 0 and abs(float(n @ -n_true)) > 0.999  # normal faces the camera (origin)
    assert fit_dominant_plane(xyz[:1, :2].reshape(-1, 3), np.random.default_rng(0)) is None


def test_focused_sampling_puts_its_share_of_points_on_the_object():
    depth, K, box, _ = tabletop_depth()
    rgb = np.zeros(depth.shape + (3,), np.uint8)
    mask = box.astype(np.int32)
    share = box.mean()
    for fraction, lo, hi in ((0.0, 0.0, 3 * share), (0.7, 0.68, 0.75)):
        cfg = InputConfig(image_size=(128, 96), n_points=400, foreground_fraction=fraction)
        out = prepare_inputs(rgb, depth, K, cfg, np.random.default_rng(3), label_maps=(mask,))
        on_box = float(np.mean(out["label_maps"][0] == 1))
        assert lo <= on_box <= hi, (fraction, on_box)
        # random order: the first quarter (RandLA-Net's first sub-sample) has the same share
        first = out["label_maps"][0][:100]
        assert abs(float(np.mean(first == 1)) - on_box) < 0.15
    with pytest.raises(ValueError, match="foreground_fraction"):
        InputConfig(foreground_fraction=1.5)


def _image(h=24, w=32):
    K = np.array([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]])
    return np.zeros((h, w, 3), np.uint8), np.full((h, w), 0.9, np.float32), K


def test_transposed_intrinsics_are_an_error_not_detections():
    rgb, depth, K = _image()
    with pytest.raises(ValueError, match=r"intrinsics must be \[\[fx, 0, cx\].*transposed"):
        prepare_inputs(rgb, depth, K.T, InputConfig((32, 24), 16), np.random.default_rng(0))


@pytest.mark.parametrize("value", [np.nan, np.inf, -1.0])
def test_non_finite_or_negative_depth_is_refused(value):
    rgb, depth, K = _image()
    depth[3, 4] = value
    with pytest.raises(ValueError, match="depth: 1 depth values are"):
        prepare_inputs(rgb, depth, K, InputConfig((32, 24), 16), np.random.default_rng(0))


def test_empty_depth_and_millimetre_depth_say_why():
    rgb, depth, K = _image()
    cfg = InputConfig((32, 24), 16)
    with pytest.raises(ValueError, match=r"none in \[0.05, 3\] m; the depth is all zero"):
        prepare_inputs(rgb, np.zeros_like(depth), K, cfg, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"median depth 900\): is the depth in millimetres\? It must be in metres"):
        prepare_inputs(rgb, depth * 1000, K, cfg, np.random.default_rng(0))


def test_input_config_round_trips_through_its_plain_form():
    cfg = InputConfig(image_size=(320, 240), n_points=2048, min_depth=0.1, max_depth=2.0,
                      foreground_fraction=0.7, plane_margin=0.02)
    d = cfg.to_dict()
    assert d["image_size"] == [320, 240] and all(type(v) in (int, float, list) for v in d.values())
    assert InputConfig.from_dict(d) == cfg
    # a bundle written before a field existed gets the field's default
    old = {k: v for k, v in d.items() if k not in ("foreground_fraction", "plane_margin")}
    assert InputConfig.from_dict(old) == InputConfig(image_size=(320, 240), n_points=2048, min_depth=0.1, max_depth=2.0)
    with pytest.raises(ValueError, match=r"unknown keys \['n_pts'\]"):
        InputConfig.from_dict({**d, "n_pts": 5})
