"""Fit to the observation (recon.fit) on the rendered top-down view of ``recon_scene_dir``:
oracle detections whose yaw and box are wrong come back close to the truth, a correct one
is left alone, and the config is checked."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from data.conventions import make_sRT, rot_y, split_sRT
from recon.fit import DepthView, FitConfig, fit_placement
from recon.matching import ModelMatcher
from recon.metrics import chamfer, object_surface_points
from recon.oracle import OracleConfig, oracle_detections
from recon.reconstruct import ReconConfig, load_ground_truth, load_scene_frames, reconstruct_scene
from recon.support import background_points, fit_table_plane, rest_on_plane

pytestmark = pytest.mark.render

ON = FitConfig(enabled=True)


@pytest.fixture(scope="module")
def top_down(recon_scene_dir, small_db):
    frame = load_scene_frames(recon_scene_dir, "top-down")[0]
    dets = oracle_detections(frame, "noisy", OracleConfig(noise=None))
    plane = fit_table_plane(background_points(frame, "noisy", frame.mask > 0))
    view = DepthView.build(frame.depth_noisy, frame.intrinsics, frame.camera_pose)
    gt = {o.instance_id: o for o in load_ground_truth(recon_scene_dir).objects}
    return frame, dets, plane, view, gt, ModelMatcher(small_db, "closed")


def heading_deg(R: np.ndarray) -> float:
    """World yaw of the canonical x axis (a mug's handle side)."""
    return math.degrees(math.atan2(R[1, 0], R[0, 0]))


def box(obj, db) -> np.ndarray:
    return db.get(obj.category, obj.model_id).extents * obj.mesh_scale


def object_chamfer_mm(a, b, db) -> float:
    return chamfer(object_surface_points(a, db.get(a.category, a.model_id)),
                   object_surface_points(b, db.get(b.category, b.model_id))).mm


def matched(det, frame, plane, matcher):
    m = matcher.match(det, frame.camera_pose, instance_id=det.instance_id)
    return m, rest_on_plane(m.placed, m.model, plane)


def turned_and_narrowed(det, yaw_deg: float, factor: float):
    R, t, s = split_sRT(det.sRT)
    return dataclasses.replace(det, sRT=make_sRT(R @ rot_y(math.radians(yaw_deg)), t, s),
                               scales=det.scales * np.array([factor, 1.0, factor]))


def test_a_mug_turned_round_and_too_narrow_comes_back(top_down, small_db):
    frame, dets, plane, view, gt, matcher = top_down
    mugs = [d for d in dets if d.category == "mug"]
    assert mugs
    for det in mugs:
        truth = gt[det.instance_id]
        m, placed = matched(turned_and_narrowed(det, 180.0, 0.5), frame, plane, matcher)
        res = fit_placement(m, placed, plane, [view], small_db, frame.camera_pose, ON)
        assert res.accepted and res.record["cost_after_mm"] < res.record["cost_before_mm"]
        dyaw = (heading_deg(res.placed.pose[:3, :3]) - heading_deg(truth.pose[:3, :3]) + 180.0) % 360.0 - 180.0
        assert abs(dyaw) < 20.0, (det.instance_id, dyaw)
        ratio = box(res.placed, small_db) / box(truth, small_db)
        assert np.all(np.abs(ratio - 1.0) < 0.2), (det.instance_id, ratio)  # from 0.5 in x and z
        assert object_chamfer_mm(truth, res.placed, small_db) < 0.5 * object_chamfer_mm(truth, placed, small_db)
        assert res.placed.tilt_deg < 1e-6
        assert res.record["seconds"] < 30.0  # generous: the test machine is shared


def test_a_shifted_and_shrunk_box_grows_back(top_down, small_db):
    frame, dets, plane, view, gt, matcher = top_down
    det = next(d for d in dets if d.category == "bowl")
    R, t, s = split_sRT(det.sRT)
    bad = dataclasses.replace(det, sRT=make_sRT(R, t + np.array([0.01, 0.0, 0.0]), s * 0.7))
    m, placed = matched(bad, frame, plane, matcher)
    res = fit_placement(m, placed, plane, [view], small_db, frame.camera_pose, ON)
    truth = gt[det.instance_id]
    assert res.accepted
    assert object_chamfer_mm(truth, res.placed, small_db) < 0.6 * object_chamfer_mm(truth, placed, small_db)


def test_a_correct_detection_stays_close(top_down, small_db):
    """Not exact: on SimKinect depth the fit tends to shrink correct boxes a little (see the report)."""
    frame, dets, plane, view, gt, matcher = top_down
    for det in dets:
        m, placed = matched(det, frame, plane, matcher)
        res = fit_placement(m, placed, plane, [view], small_db, frame.camera_pose, ON)
        truth = gt[det.instance_id]
        before, after = object_chamfer_mm(truth, placed, small_db), object_chamfer_mm(truth, res.placed, small_db)
        assert after < before + 6.0, (det.category, before, after)
        if not res.accepted:
            assert res.placed == placed and res.model is m.model


def test_disabled_leaves_placements_unchanged(top_down, small_db):
    frame, dets, plane, view, _, matcher = top_down
    m, placed = matched(turned_and_narrowed(dets[0], 180.0, 0.5), frame, plane, matcher)
    res = fit_placement(m, placed, plane, [view], small_db, frame.camera_pose, FitConfig(enabled=False))
    assert res.placed is placed and not res.accepted


def test_pipeline_records_the_fit(recon_scene_dir, small_db):
    cfg = ReconConfig(model_set="closed", refine=False, oracle=OracleConfig(noise=None), fit=ON)
    res = reconstruct_scene(recon_scene_dir, small_db, cfg)
    recs = res.spec.provenance["objects"]
    assert len(recs) == len(res.spec.objects) > 0
    for rec, o in zip(recs, res.spec.objects, strict=True):
        fit = rec["fit"]
        assert {"cost_before_mm", "cost_after_mm", "accepted", "model_rechosen", "seconds"} <= set(fit)
        assert rec["model_id"] == o.model_id
    assert "fit" in res.timings
    off = reconstruct_scene(recon_scene_dir, small_db, dataclasses.replace(cfg, fit=FitConfig(enabled=False)))
    assert all("fit" not in r for r in off.spec.provenance["objects"])


@pytest.mark.parametrize("field,value", [("models", 0), ("model_points", 3), ("max_shift_m", -0.01),
                                         ("min_scale", 1.5), ("max_scale", 0.5), ("loss_scale_m", 0.0),
                                         ("free_space_tolerance_m", float("nan")), ("min_improvement_frac", 1.0),
                                         ("mug_yaw_starts_deg", ())])
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        FitConfig(**{field: value})


def test_command_line_flag(tmp_path):
    from recon.__main__ import parse_command_line

    _, cfg = parse_command_line(["--frames", str(tmp_path), "--out", str(tmp_path), "--oracle", "--no-fit"])
    assert cfg.fit.enabled is False
