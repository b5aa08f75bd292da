"""Oracle detections from frame sidecars, and the pose-noise model."""

import math

import numpy as np
import pytest

from data.conventions import make_sRT, split_sRT
from data.nocs_format import read_frame
from data.rotations import so3_exp
from recon.oracle import OracleConfig, PoseNoise, instance_rng, oracle_detections, perturb_pose


def test_exact_oracle_reproduces_the_labels_and_points_lie_on_the_objects(recon_scene_dir, small_db, small_scene):
    frame = read_frame(recon_scene_dir, "0000")
    dets = oracle_detections(frame, "clean", OracleConfig(noise=None, erode_px=1))
    assert [d.instance_id for d in dets] == [i.instance_id for i in frame.instances]
    by_id = {o.instance_id: o for o in small_scene.objects}
    T_cw = np.linalg.inv(frame.camera_pose)
    for d, lab in zip(dets, frame.instances, strict=True):
        np.testing.assert_array_equal(d.sRT, lab.sRT)
        np.testing.assert_array_equal(d.scales, lab.scales)
        assert d.info["source"] == "oracle" and "noise" not in d.info
        assert d.mask.sum() <= (frame.mask == lab.instance_id).sum()
        # Observed points are on the object's surface (1 mm depth PNG quantisation).
        o = by_id[lab.instance_id]
        m = small_db.get(o.category, o.model_id)
        surf = m.surface_points(4096)[0] * o.mesh_scale
        T = T_cw @ o.pose
        surf = surf @ T[:3, :3].T + T[:3, 3]
        from scipy.spatial import cKDTree

        dist = cKDTree(surf).query(d.points)[0]
        assert np.median(dist) < 0.003, (o.category, np.median(dist))


def test_noise_has_the_stated_rms_and_is_reproducible():
    rng = np.random.default_rng(0)
    noise = PoseNoise(rot_deg=5.0, trans_m=0.01, scale_frac=0.05)
    R0 = so3_exp([0.3, -0.2, 0.1])
    sRT = make_sRT(R0, [0.1, 0.2, 0.9], 0.2)
    scales = np.array([0.6, 0.5, 0.62])
    scales /= np.linalg.norm(scales)
    rots, trans, exts = [], [], []
    for _ in range(4000):
        s2, sc2, applied = perturb_pose(sRT, scales, noise, rng)
        R, t, s = split_sRT(s2)
        rots.append(math.degrees(math.acos(np.clip((np.trace(R0.T @ R) - 1) / 2, -1, 1))))
        trans.append(np.linalg.norm(t - sRT[:3, 3]))
        exts.append(np.log(s * sc2 / (0.2 * scales)))
        assert applied["rot_deg"] == pytest.approx(rots[-1], abs=1e-6)
        assert np.linalg.norm(sc2) == pytest.approx(1.0)
    assert math.sqrt(np.mean(np.square(rots))) == pytest.approx(5.0, rel=0.05)
    assert math.sqrt(np.mean(np.square(trans))) == pytest.approx(0.01, rel=0.05)
    np.testing.assert_allclose(np.std(exts, axis=0), 0.05, rtol=0.06)
    a = perturb_pose(sRT, scales, noise, instance_rng(0, "scene", 0, 3))
    b = perturb_pose(sRT, scales, noise, instance_rng(0, "scene", 0, 3))
    c = perturb_pose(sRT, scales, noise, instance_rng(0, "scene", 0, 4))
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.allclose(a[0], c[0])


def test_noisy_oracle_records_what_it_applied(recon_scene_dir):
    frame = read_frame(recon_scene_dir, "0000")
    clean = oracle_detections(frame, "noisy", OracleConfig(noise=None))
    noisy = oracle_detections(frame, "noisy", OracleConfig(noise=PoseNoise(), seed=1))
    again = oracle_detections(frame, "noisy", OracleConfig(noise=PoseNoise(), seed=1))
    for c, n, a in zip(clean, noisy, again, strict=True):
        np.testing.assert_array_equal(n.sRT, a.sRT)
        assert not np.allclose(c.sRT, n.sRT)
        assert set(n.info["noise"]) == {"rot_deg", "trans_m", "extent_factors"}
        np.testing.assert_array_equal(c.points, n.points)  # noise is on the pose, not the points


def test_pose_noise_parsing():
    assert PoseNoise.parse("5,0.01,0.05") == PoseNoise(5.0, 0.01, 0.05)
    assert PoseNoise.parse("0") is None and PoseNoise.parse("none") is None and PoseNoise.parse("0,0,0") is None
    with pytest.raises(ValueError, match="3 comma-separated"):
        PoseNoise.parse("5,0.01")
    with pytest.raises(ValueError, match="rot_deg,trans_m,scale_frac"):
        PoseNoise.parse("five,1,2")
    with pytest.raises(ValueError, match="trans_m"):
        PoseNoise(trans_m=-1.0)
