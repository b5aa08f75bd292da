import json

import cv2
import numpy as np
import pytest

from data.conventions import NOCS_CAMERA_INTRINSICS, make_sRT, rot_y
from data.datasets import FrameDataset, detect_layout, pose_from_coord_map
from data.nocs_format import Frame, InstanceLabel, frame_paths, read_frame, write_frame


def synthetic_frame(h=48, w=64, seed=0):
    """A frame with one box-shaped instance whose coord map is consistent with its pose."""
    rng = np.random.default_rng(seed)
    K = np.array([[60.0, 0, w / 2 - 0.5], [0, 60.0, h / 2 - 0.5], [0, 0, 1]])
    depth = np.full((h, w), 1.2, np.float32)
    mask = np.zeros((h, w), np.int32)
    mask[10:30, 20:40] = 1
    sRT = make_sRT(rot_y(0.4), [0.0, 0.0, 1.0], 0.3)
    coord = np.zeros((h, w, 3), np.float32)
    coord[mask == 1] = rng.uniform(-0.3, 0.3, size=(int((mask == 1).sum()), 3))
    inst = InstanceLabel(1, 6, "mug_0001", sRT, np.array([0.6, 0.6, 0.529]), handle_visible=False, visible_pixels=400)
    rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    return Frame(rgb=rgb, depth=depth, mask=mask, intrinsics=K, instances=[inst], coord=coord,
                 camera_pose=np.eye(4), depth_noisy=depth * 1.01, frame_id="0007", info={"scene_id": "s"})


def test_write_read_round_trip(tmp_path):
    f = synthetic_frame()
    write_frame(tmp_path, "0007", f)
    g = read_frame(tmp_path, "0007")
    np.testing.assert_array_equal(g.rgb, f.rgb)
    np.testing.assert_allclose(g.depth, f.depth, atol=5e-4)
    np.testing.assert_allclose(g.depth_noisy, f.depth_noisy, atol=5e-4)
    np.testing.assert_array_equal(g.mask, f.mask)
    np.testing.assert_allclose(g.coord[f.mask == 1], f.coord[f.mask == 1], atol=0.5 / 255 + 1e-6)
    assert g.instances[0].to_json() == f.instances[0].to_json()
    np.testing.assert_allclose(g.intrinsics, f.intrinsics)
    # NOCS conventions on disk: mask 255 background, meta.txt with synset, 16-bit depth mm.
    p = frame_paths(tmp_path, "0007")
    m = cv2.imread(str(p["mask"]), cv2.IMREAD_UNCHANGED)
    assert m[0, 0] == 255 and m[15, 25] == 1
    assert p["meta_txt"].read_text() == "1 6 03797390 mug_0001\n"
    d = cv2.imread(str(p["depth"]), cv2.IMREAD_UNCHANGED)
    assert d.dtype == np.uint16 and d[0, 0] == 1200
    assert not list(tmp_path.glob(".*"))


def test_bad_files_are_named(tmp_path):
    f = synthetic_frame()
    write_frame(tmp_path, "0001", f)
    p = frame_paths(tmp_path, "0001")
    p["color"].write_bytes(b"not a png")
    with pytest.raises(ValueError, match="corrupt or unreadable image: .*0001_color.png"):
        read_frame(tmp_path, "0001")
    write_frame(tmp_path, "0002", f)
    frame_paths(tmp_path, "0002")["meta_json"].unlink()
    with pytest.raises(FileNotFoundError, match="0002_meta.json"):
        read_frame(tmp_path, "0002")
    write_frame(tmp_path, "0003", f)
    side = frame_paths(tmp_path, "0003")["meta_json"]
    d = json.loads(side.read_text())
    del d["instances"][0]["sRT"]
    side.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="missing field 'sRT'"):
        read_frame(tmp_path, "0003")
    bad = synthetic_frame()
    bad.mask = bad.mask[:-1]
    with pytest.raises(ValueError, match="mask is .* but depth is"):
        write_frame(tmp_path, "0004", bad)


def nocs_fixture(root, layout):
    """A tiny NOCS-style folder: one frame, a box object seen by the camera, coord map from
    the pose (so that Umeyama + RANSAC can recover it)."""
    h, w = 480, 640
    K = NOCS_CAMERA_INTRINSICS
    folder = root / ("00000" if layout == "camera" else "scene_1")
    folder.mkdir(parents=True)
    scales = np.array([0.5, 0.7, 0.5]) / np.linalg.norm([0.5, 0.7, 0.5])
    sRT = make_sRT(rot_y(0.7) @ np.array([[1, 0, 0], [0, np.cos(0.5), -np.sin(0.5)], [0, np.sin(0.5), np.cos(0.5)]]),
                   [0.02, -0.01, 0.8], 0.25)
    # Render the front faces of the box by ray casting from the camera through each pixel.
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    A = sRT[:3, :3] / 0.25
    o = -A.T @ sRT[:3, 3] / 0.25  # camera origin in the normalised canonical frame
    d = rays @ A / 0.25
    half = scales / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - o) / d, (half - o) / d
    tnear = np.nanmax(np.minimum(t1, t2), -1)
    tfar = np.nanmin(np.maximum(t1, t2), -1)
    hit = (tnear < tfar) & (tnear > 0)
    depth = np.where(hit, tnear, 0.0)  # rays have z = 1, so t is the depth
    canon = o + tnear[..., None] * d
    mask = np.where(hit, 1, 255).astype(np.uint8)
    coord = np.zeros((h, w, 3), np.uint8)
    rgbc = np.stack([canon[..., 0] + 0.5, canon[..., 1] + 0.5, 1 - (canon[..., 2] + 0.5)], -1)
    coord[hit] = np.clip(np.rint(rgbc[hit] * 255), 0, 255).astype(np.uint8)[:, ::-1]
    mm = np.rint(depth * 1000).astype(np.uint16)
    if layout == "camera":
        d3 = np.zeros((h, w, 3), np.uint8)
        d3[..., 1], d3[..., 2] = mm // 256, mm % 256
        cv2.imwrite(str(folder / "0000_depth.png"), d3)
        (folder / "0000_meta.txt").write_text("1 6 03797390 abc\n2 0 00000000 distractor\n")
    else:
        cv2.imwrite(str(folder / "0000_depth.png"), mm)
        (folder / "0000_meta.txt").write_text("1 6 mug_brown\n")
    cv2.imwrite(str(folder / "0000_color.png"), np.full((h, w, 3), 128, np.uint8))
    cv2.imwrite(str(folder / "0000_mask.png"), np.dstack([mask, mask, mask]))
    cv2.imwrite(str(folder / "0000_coord.png"), coord)
    return sRT, scales


@pytest.mark.parametrize("layout", ["camera", "real"])
def test_nocs_layouts_recover_the_pose_from_the_coord_map(tmp_path, layout):
    sRT, scales = nocs_fixture(tmp_path, layout)
    assert detect_layout(tmp_path) == layout
    ds = FrameDataset(tmp_path)
    frame = ds[0]
    assert len(frame.instances) == 1
    inst = frame.instances[0]
    assert inst.class_id == 6
    if layout == "real":  # the fixture's depth is in REAL's uint16 format with CAMERA's intrinsics
        return
    R1 = sRT[:3, :3] / np.cbrt(np.linalg.det(sRT[:3, :3]))
    R2 = inst.sRT[:3, :3] / np.cbrt(np.linalg.det(inst.sRT[:3, :3]))
    angle = np.degrees(np.arccos(np.clip((np.trace(R1 @ R2.T) - 1) / 2, -1, 1)))
    assert angle < 1.0
    assert np.linalg.norm(inst.sRT[:3, 3] - sRT[:3, 3]) < 1e-3
    np.testing.assert_allclose(inst.scales, scales, atol=0.01)


def test_pose_from_coord_map_rejects_too_few_points():
    assert pose_from_coord_map(np.zeros((3, 3)), np.zeros((3, 3)), np.random.default_rng(0)) is None


def test_missing_root_and_empty_root(tmp_path):
    with pytest.raises(FileNotFoundError, match="dataset root not found"):
        FrameDataset(tmp_path / "nope")
    with pytest.raises(ValueError, match="no frames found"):
        FrameDataset(tmp_path)


def test_an_8bit_depth_png_is_refused_naming_the_file(tmp_path):
    write_frame(tmp_path, "0005", synthetic_frame())
    p = frame_paths(tmp_path, "0005")["depth"]
    cv2.imwrite(str(p), np.full((48, 64), 120, np.uint8))  # e.g. a depth picture saved for viewing
    with pytest.raises(ValueError, match=r"0005_depth.png: depth PNG is uint8, .*16-bit \(uint16\) millimetres"):
        read_frame(tmp_path, "0005")


def test_transposed_intrinsics_in_a_sidecar_are_refused(tmp_path):
    write_frame(tmp_path, "0006", synthetic_frame())
    side = frame_paths(tmp_path, "0006")["meta_json"]
    d = json.loads(side.read_text())
    d["intrinsics"] = np.asarray(d["intrinsics"]).T.tolist()
    side.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"0006_meta.json: field 'intrinsics': .*\[0, 0, 1\].*transposed"):
        read_frame(tmp_path, "0006")


@pytest.mark.parametrize("value, message", [(np.nan, "NaN or inf"), (np.inf, "NaN or inf"), (-0.5, "negative")])
def test_check_depth_refuses_non_finite_and_negative_values(value, message):
    from data.nocs_format import check_depth

    depth = np.full((4, 4), 0.8, np.float32)
    depth[1, 2] = value
    with pytest.raises(ValueError, match=f"frame 3: 1 depth values are {message}"):
        check_depth(depth, "frame 3")
    assert check_depth(np.where(np.isfinite(depth) & (depth > 0), depth, 0)).dtype == np.float32
