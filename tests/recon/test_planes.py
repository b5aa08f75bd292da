"""The plane-based baseline (thesis 3.2.1): its pieces and a whole scene."""

import math

import numpy as np
import pytest

from data.conventions import rot_z, tilt_deg
from data.nocs_format import read_frame
from data.scene_spec import SceneSpec
from recon.baselines.planes import (
    PlanesConfig,
    cube_rotations,
    extract_planes,
    min_area_rectangle,
    reconstruct_planes,
)
from recon.collision import penetration_depth, pose_hulls
from recon.oracle import OracleConfig, oracle_detections
from recon.support import TablePlane


def test_cube_rotations_form_the_rotation_group_of_the_cube():
    Q = cube_rotations()
    assert Q.shape == (24, 3, 3)
    assert np.allclose([np.linalg.det(q) for q in Q], 1.0)
    keys = {tuple(q.astype(int).ravel()) for q in Q}
    assert len(keys) == 24
    assert all(tuple((a @ b).astype(int).ravel()) in keys for a in Q for b in Q)  # closed


def test_min_area_rectangle_recovers_a_rotated_rectangle():
    rng = np.random.default_rng(0)
    xy = rng.uniform([-0.05, -0.02], [0.05, 0.02], (2000, 2))
    xy = np.concatenate([xy, [[-0.05, -0.02], [0.05, -0.02], [0.05, 0.02], [-0.05, 0.02]]])
    xy = xy @ rot_z(0.6)[:2, :2].T + [0.3, -0.1]
    c, yaw, ext = min_area_rectangle(xy)
    np.testing.assert_allclose(c, [0.3, -0.1], atol=1e-9)
    assert sorted(ext) == pytest.approx([0.04, 0.1], abs=1e-9)
    # The yaw is defined up to quarter turns.
    assert min(abs((yaw - 0.6 + math.pi / 4) % (math.pi / 2) - math.pi / 4), 1) < 1e-9


def box_surface(rng, n, half):
    pts, nrm = [], []
    for axis in range(3):
        for sign in (-1, 1):
            p = rng.uniform(-half, half, (n, 3))
            p[:, axis] = sign * half[axis]
            nn = np.zeros((n, 3))
            nn[:, axis] = sign
            pts.append(p)
            nrm.append(nn)
    return np.concatenate(pts), np.concatenate(nrm)


def test_planes_of_a_box_and_of_a_cylinder():
    rng = np.random.default_rng(1)
    pts, nrm = box_surface(rng, 400, np.array([0.05, 0.04, 0.03]))
    planes = extract_planes(pts, nrm, PlanesConfig(min_plane_fraction=0.05))
    normals = sorted(tuple(np.round(p.normal).astype(int)) for p in planes)
    assert normals == sorted([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)])
    for p in planes:  # outward, centred on the face
        assert p.centre @ p.normal > 0.02
    # A cylinder: its two caps are planes; no band of the curved wall passes for one.
    a = rng.uniform(0, 2 * math.pi, 4000)
    wall = np.c_[0.03 * np.cos(a), rng.uniform(-0.06, 0.06, 4000), 0.03 * np.sin(a)]
    wall_n = np.c_[np.cos(a), np.zeros(4000), np.sin(a)]
    r, b = 0.03 * np.sqrt(rng.uniform(0, 1, 700)), rng.uniform(0, 2 * math.pi, 700)
    caps = [np.c_[r * np.cos(b), np.full(700, s * 0.06), r * np.sin(b)] for s in (-1, 1)]
    cap_n = [np.tile([0.0, s, 0.0], (700, 1)) for s in (-1, 1)]
    cfg = PlanesConfig()
    pts, nrm = np.concatenate([wall, *caps]), np.concatenate([wall_n, *cap_n])
    planes = extract_planes(pts, nrm, cfg, max_spread_deg=cfg.model_normal_spread_deg)
    assert sorted(tuple(np.round(p.normal).astype(int)) for p in planes) == [(0, -1, 0), (0, 1, 0)]


def test_baseline_reconstructs_a_rendered_scene(recon_scene_dir, small_db, small_scene):
    frame = read_frame(recon_scene_dir, "0000")
    dets = oracle_detections(frame, "noisy", OracleConfig(noise=None))
    table = TablePlane(np.array([0.0, 0.0, 1.0]), 0.0)
    cfg = PlanesConfig(candidates=3)
    res = reconstruct_planes(dets, frame.camera_pose, table, small_db, "closed", cfg,
                             instance_ids=[d.instance_id for d in dets])
    assert len(res.placed) == len(dets) and not res.skipped
    spec = SceneSpec("planes", objects=res.placed)  # a valid spec
    gt = {o.instance_id: o for o in small_scene.objects}
    for o, c in zip(spec.objects, res.chosen, strict=True):
        assert o.category == gt[o.instance_id].category
        assert tilt_deg(o.pose[:3, :3]) < 1e-6  # the up term keeps the 24-orientation search upright
        assert pose_hulls(c.model, o).min_z == pytest.approx(cfg.support_clearance_m, abs=1e-9)
        assert np.linalg.norm(np.array(o.position[:2]) - gt[o.instance_id].position[:2]) < 0.03
        assert 0.5 < c.scale < 2.0  # partial views of hollow objects can mislead its box (see the docstring)
    # Min-conflict never ends with more penetration than the best-cost choice had.
    hull = [[cand.hulls for cand in cands] for cands in res.candidates]
    first = 0.0
    for i in range(len(hull)):
        for j in range(i + 1, len(hull)):
            first += penetration_depth(hull[i][0], hull[j][0])
    assert res.penetration_m <= first + 1e-12


def test_bad_detections_are_skipped(recon_scene_dir, small_db):
    frame = read_frame(recon_scene_dir, "0000")
    dets = oracle_detections(frame, "clean", OracleConfig(noise=None))[:2]
    dets[0].points = np.zeros((0, 3))
    dets[1].class_id = 3  # camera: no tabletop models
    res = reconstruct_planes(dets, frame.camera_pose, TablePlane(np.array([0.0, 0.0, 1.0]), 0.0), small_db)
    assert res.placed == [] and len(res.skipped) == 2
