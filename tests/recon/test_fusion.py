"""Multi-view fusion of detections in the world frame."""

import math

import numpy as np
import pytest

from data.conventions import look_at_opencv, make_sRT, rot_x, rot_z, split_sRT
from data.rotations import project_to_rotation
from posenet.detection import Detection
from recon.fusion import FusionConfig, average_rotation, fuse_detections, weighted_median
from recon.oracle import PoseNoise, perturb_pose

# (class id, centre, yaw, extents) of three objects standing on the table (world frame).
OBJECTS = [(1, (0.0, 0.0, 0.1), 0.3, (0.07, 0.2, 0.07)), (6, (0.12, 0.05, 0.05), 1.2, (0.12, 0.1, 0.09)),
           (2, (-0.1, 0.1, 0.03), 0.0, (0.15, 0.06, 0.15))]


def world_pose(yaw, centre):
    T = np.eye(4)
    T[:3, :3] = rot_z(yaw) @ rot_x(math.pi / 2)
    T[:3, 3] = centre
    return T


def views(n_views=4, noise=PoseNoise(), seed=0, relabel=None):
    rng = np.random.default_rng(seed)
    out = []
    for v in range(n_views):
        a = 2 * math.pi * v / n_views
        cam = look_at_opencv((0.6 * math.cos(a), 0.6 * math.sin(a), 0.6), (0, 0, 0.05))
        T_cw = np.linalg.inv(cam)
        dets = []
        for k, (cls, c, yaw, ext) in enumerate(OBJECTS):
            T = T_cw @ world_pose(yaw, c)
            diag = float(np.linalg.norm(ext))
            sRT, scales = make_sRT(T[:3, :3], T[:3, 3], diag), np.asarray(ext) / diag
            if noise is not None:
                sRT, scales, _ = perturb_pose(sRT, scales, noise, rng)
            pts_world = np.asarray(c) + rng.normal(0, 0.02, (50, 3))
            pts = pts_world @ T_cw[:3, :3].T + T_cw[:3, 3]
            label = relabel.get((v, k), cls) if relabel else cls
            dets.append(Detection(class_id=label, score=0.9, sRT=sRT, scales=scales, points=pts, instance_id=k + 1,
                                  handle_visible=True, info={"frame_id": f"{v:04d}"}))
        out.append((dets, cam))
    return out


def test_exact_views_fuse_to_the_exact_objects():
    fused = fuse_detections(views(noise=None))
    assert sorted(d.class_id for d in fused) == [1, 2, 6]
    for d in fused:
        cls, c, yaw, ext = next(o for o in OBJECTS if o[0] == d.class_id)
        R, t, _ = split_sRT(d.sRT)
        np.testing.assert_allclose(t, c, atol=1e-9)
        np.testing.assert_allclose(d.extents, ext, atol=1e-9)
        np.testing.assert_allclose(R[:, 1], [0, 0, 1], atol=1e-9)
        if cls == 6:  # the asymmetric mug keeps its heading
            np.testing.assert_allclose(R, world_pose(yaw, c)[:3, :3], atol=1e-9)
        assert d.info["views"] == [0, 1, 2, 3] and len(d.points) == 200
        assert len(d.info["camera_centres"]) == 4


def test_noisy_views_average_out():
    per_view, fused_err = [], []
    for seed in range(8):
        vs = views(noise=PoseNoise(5.0, 0.01, 0.05), seed=seed)
        for dets, cam in vs:
            for d in dets:
                c = next(o[1] for o in OBJECTS if o[0] == d.class_id)
                per_view.append(np.linalg.norm(cam[:3, :3] @ d.sRT[:3, 3] + cam[:3, 3] - c))
        for d in fuse_detections(vs):
            c = next(o[1] for o in OBJECTS if o[0] == d.class_id)
            fused_err.append(np.linalg.norm(d.sRT[:3, 3] - c))
    assert np.mean(fused_err) < 0.8 * np.mean(per_view)


def test_a_misclassified_view_is_outvoted():
    fused = fuse_detections(views(noise=None, relabel={(2, 0): 4}))  # view 2 calls the bottle a can
    assert sorted(d.class_id for d in fused) == [1, 2, 6]
    bottle = next(d for d in fused if d.class_id == 1)
    assert bottle.info["fused_classes"] == [1, 4]
    separate = fuse_detections(views(noise=None, relabel={(2, 0): 4}), FusionConfig(merge_classes=False))
    assert sorted(d.class_id for d in separate) == [1, 2, 4, 6]


def test_min_views_drops_single_sightings():
    vs = views(noise=None)
    extra = Detection(class_id=4, score=0.5, sRT=make_sRT(np.eye(3), [0.5, 0.5, 0.5], 0.1),
                      scales=np.ones(3) / math.sqrt(3), points=np.zeros((5, 3)))
    vs[0][0].append(extra)
    assert len(fuse_detections(vs)) == 4  # 0.25 of the 4 views: one sighting is enough
    assert len(fuse_detections(vs, FusionConfig(min_views=2))) == 3
    assert len(fuse_detections(vs, FusionConfig(min_view_fraction=0.5))) == 3  # 2 of 4 views


def test_required_views_scale_with_the_views_given():
    cfg = FusionConfig()
    assert [cfg.required_views(n) for n in (1, 2, 4, 8, 11)] == [1, 1, 1, 2, 3]
    assert FusionConfig(min_views=5).required_views(2) == 2  # never more than the views there are
    with pytest.raises(ValueError, match="min_view_fraction"):
        FusionConfig(min_view_fraction=1.5)


def test_average_rotation_and_weighted_median():
    rng = np.random.default_rng(0)
    R = project_to_rotation(rng.normal(size=(3, 3)))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    base = rot_z(0.4) @ rot_x(math.pi / 2)
    far = rot_x(math.radians(80)) @ base  # an outlier
    Rs = [rot_z(e) @ base for e in (-0.02, 0.0, 0.02)] + [far]
    np.testing.assert_allclose(average_rotation(Rs, np.ones(4), False, 30.0), base, atol=1e-3)
    sym = average_rotation(Rs, np.array([1.0, 1.0, 2.0, 1.0]), True, 30.0)
    np.testing.assert_allclose(sym[:, 1], base[:, 1], atol=1e-9)
    np.testing.assert_allclose(weighted_median(np.array([[1.0], [2.0], [10.0]]), np.array([1, 1, 1.0])), [2.0])
    with pytest.raises(ValueError):
        FusionConfig(centre_radius_m=0.0)
