"""Recovery of objects the detector missed, and duplicate removal (recon.recover), on the
rendered top-down view of ``recon_scene_dir`` with SimKinect depth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from recon.matching import ModelMatcher
from recon.oracle import OracleConfig, oracle_detections
from recon.reconstruct import ReconConfig, load_scene_frames, reconstruct_scene
from recon.recover import (
    RecoveryConfig,
    clip_convex,
    convex_hull_xy,
    footprint_overlap,
    polygon_area,
    recover_detections,
    remove_duplicates,
    voxel_means,
)
from recon.support import background_points, fit_table_plane

pytestmark = pytest.mark.render


@pytest.fixture(scope="module")
def top_down(recon_scene_dir):
    frame = load_scene_frames(recon_scene_dir, "top-down")[0]
    dets = oracle_detections(frame, "noisy", OracleConfig(noise=None))
    plane = fit_table_plane(background_points(frame, "noisy", frame.mask > 0))
    return frame, dets, plane


def world_xy(det, T):
    return (T[:3, :3] @ det.sRT[:3, 3] + T[:3, 3])[:2]


def test_nothing_is_recovered_when_every_object_is_detected(top_down, small_db):
    frame, dets, plane = top_down
    found = recover_detections(frame.depth_noisy, frame.intrinsics, frame.camera_pose, plane, dets,
                               ModelMatcher(small_db, "closed"))
    assert found == []


def test_each_missed_object_comes_back_once_where_it_stands(top_down, small_db):
    frame, dets, plane = top_down
    T = frame.camera_pose
    matcher = ModelMatcher(small_db, "closed")
    right_class = 0
    for k, missed in enumerate(dets):
        found = recover_detections(frame.depth_noisy, frame.intrinsics, T, plane, dets[:k] + dets[k + 1:], matcher)
        assert len(found) == 1, (missed.category, [d.category for d in found])
        rec = found[0]
        assert np.linalg.norm(world_xy(rec, T) - world_xy(missed, T)) < 0.035, missed.category
        assert rec.info["source"] == "recovered" and rec.mask.any() and len(rec.points) > 0
        # upright box: canonical y along world up, height within 2 cm of the truth
        up = T[:3, :3] @ (rec.sRT[:3, 1] / np.linalg.norm(rec.sRT[:3, 1]))
        assert up[2] > 0.999
        assert abs(rec.extents[1] - missed.extents[1]) < 0.02, (missed.category, rec.extents, missed.extents)
        right_class += rec.class_id == missed.class_id
    assert right_class >= 2, right_class  # the best-fitting models' class: a guess from one view (3 of 7 here)


def test_recovery_off_gives_nothing(top_down, small_db):
    frame, dets, plane = top_down
    found = recover_detections(frame.depth_noisy, frame.intrinsics, frame.camera_pose, plane, dets[1:],
                               ModelMatcher(small_db, "closed"), RecoveryConfig(enabled=False))
    assert found == []


def test_a_duplicate_keeps_the_better_supported_detection(top_down):
    frame, dets, _ = top_down
    T = frame.camera_pose
    best = max(dets, key=lambda d: len(d.points))
    weak = dataclasses.replace(best, class_id=1 if best.class_id != 1 else 4, points=best.points[:20],
                               instance_id=99)
    kept, removed = remove_duplicates([*dets, weak], T)
    assert [d.instance_id for d in kept] == [d.instance_id for d in dets]
    assert len(removed) == 1 and removed[0]["instance_id"] == 99 and "duplicate" in removed[0]["reason"]
    kept, removed = remove_duplicates([*dets, weak], T, RecoveryConfig(dedupe=False))
    assert len(kept) == len(dets) + 1 and not removed


def test_footprint_overlap_of_squares():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    shifted = square + [0.5, 0.0]
    assert polygon_area(clip_convex(square, shifted)) == pytest.approx(0.5)
    assert footprint_overlap(square, shifted) == pytest.approx(0.5)
    assert footprint_overlap(square, square * 0.5) == pytest.approx(1.0)  # the smaller one inside
    assert footprint_overlap(square, square + [2.0, 0.0]) == 0.0


def test_convex_hull_xy_is_counter_clockwise_and_empty_when_degenerate():
    pts = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], dtype=float)
    hull = convex_hull_xy(pts)
    assert len(hull) == 4 and polygon_area(hull) == pytest.approx(1.0)
    x, y = hull[:, 0], hull[:, 1]
    assert np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) > 0  # signed area: counter-clockwise
    assert len(convex_hull_xy(pts[:2])) == 0
    assert len(convex_hull_xy(np.array([[0, 0], [1, 1], [2, 2.0]]))) == 0  # collinear


def test_voxel_means_average_each_cell_and_index_every_point():
    pts = np.array([[0.001, 0.001, 0.0], [0.003, 0.001, 0.0], [0.011, 0.0, 0.0]])
    centres, inverse = voxel_means(pts, 0.004)
    assert len(centres) == 2 and inverse.shape == (3,)
    assert inverse[0] == inverse[1] != inverse[2]
    np.testing.assert_allclose(centres[inverse[0]], [0.002, 0.001, 0.0])
    np.testing.assert_allclose(centres[inverse[2]], pts[2])
    empty, idx = voxel_means(pts[:0], 0.004)
    assert empty.shape == (0, 3) and idx.shape == (0,)


def test_reconstruction_restores_a_missed_object(recon_scene_dir, small_db, monkeypatch):
    """A detector that misses one object still gives a twin with as many objects as the scene;
    with recovery off (the thesis's pipeline) the object is absent."""
    from recon import oracle

    every = oracle.oracle_detections

    def missing_first(frame, depth, cfg):
        return every(frame, depth, cfg)[1:]

    monkeypatch.setattr(oracle, "oracle_detections", missing_first)
    cfg = ReconConfig(model_set="closed", refine=False, oracle=OracleConfig(noise=None))
    res = reconstruct_scene(recon_scene_dir, small_db, cfg)
    n_gt = len(load_scene_frames(recon_scene_dir, "top-down")[0].instances)
    assert len(res.spec.objects) == n_gt
    assert sum(m.detection.info.get("source") == "recovered" for m in res.matches) == 1
    off = reconstruct_scene(recon_scene_dir, small_db,
                            dataclasses.replace(cfg, recovery=RecoveryConfig(enabled=False)))
    assert len(off.spec.objects) == n_gt - 1
