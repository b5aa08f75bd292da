"""posenet.diagnostics: every GT object matched or given the reason it was missed.

The network outputs are built from the synthetic scenes' exact targets (what a perfect
network would predict) and then broken in one known way per test, so that each reason's
outcome is known; the voting itself runs for real.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from data.conventions import look_at_opencv, make_sRT, rot_x, rot_y
from data.nocs_format import InstanceLabel
from posenet.diagnostics import (
    MATCHED,
    REASONS,
    Candidate,
    ObjectRecord,
    best_match,
    camera_elevation_deg,
    diagnose_outputs,
    diagnose_points,
    drop_reason_key,
    elevation_band,
    group_records,
    summarize,
)
from posenet.network.synthetic import synthetic_box_batch
from posenet.voting import VotingConfig

# Non-symmetric classes (mug with its handle visible, camera, laptop): voting recovers the
# exact boxes, so a perfect network gives IoU 1.
CLASSES = (6, 3, 5)


def scene(classes=CLASSES, seed=3):
    """A synthetic frame (batch of 1) with one box per entry of ``classes`` (instance ids 1..)."""
    batch = synthetic_box_batch(1, 120, 160, 2048, n_objects=len(classes), seed=seed)
    cls = torch.tensor((0, *classes))
    batch["labels"][0] = cls[batch["instance_labels"][0]]
    batch["gt_class_ids"][0] = torch.tensor(classes)
    return batch


def perfect_outputs(batch):
    """Confident one-hot logits and the exact offsets: what a perfect network predicts."""
    logits = torch.nn.functional.one_hot(batch["labels"], 7).permute(0, 2, 1).float() * 8.0
    return {"seg_logits": logits, "ctr_offsets": batch["ctr_offsets"].clone(), "kp_offsets": batch["kp_offsets"].clone()}


def gt_of(batch) -> list[InstanceLabel]:
    return [InstanceLabel(int(batch["gt_instance_ids"][0, m]), int(batch["gt_class_ids"][0, m]), "",
                          batch["gt_sRT"][0, m].double().numpy(), batch["gt_scales"][0, m].double().numpy(),
                          handle_visible=True)
            for m in range(batch["gt_class_ids"].shape[1])]


def diagnose(batch, outputs, point_instance=None, voting=None):
    inst = batch["instance_labels"][0].numpy() if point_instance is None else point_instance
    records, _ = diagnose_outputs(outputs, batch["cloud"], inst, gt_of(batch), voting or VotingConfig())
    return {r.instance_id: r for r in records}


def test_a_perfect_network_matches_every_object_with_exact_figures():
    batch = scene()
    recs = diagnose(batch, perfect_outputs(batch))
    assert sorted(recs) == [1, 2, 3]
    for r in recs.values():
        assert r.status == MATCHED and not r.shared
        assert r.n_points == int((batch["instance_labels"][0] == r.instance_id).sum()) >= 10
        assert r.class_fraction == 1.0
        assert r.iou_exact == pytest.approx(1.0, abs=1e-3) and r.iou_nocs > 0.99
        np.testing.assert_allclose(r.extent_ratio, 1.0, atol=1e-3)
        assert r.tilt_deg < 0.1 and abs(r.yaw_deg) < 0.1 and r.trans_cm < 0.01


def test_an_object_with_three_sampled_points_is_few_points():
    batch = scene()
    out = perfect_outputs(batch)
    inst = batch["instance_labels"][0].numpy().copy()
    on = np.flatnonzero(inst == 2)
    hidden = on[3:]  # all but 3 of its points occluded: background in label and prediction
    inst[hidden] = 0
    out["seg_logits"][0, :, hidden] = 0.0
    out["seg_logits"][0, 0, hidden] = 8.0
    recs = diagnose(batch, out, inst)
    assert recs[2].status == "few_points" and recs[2].n_points == 3
    assert recs[1].status == recs[3].status == MATCHED


@pytest.mark.parametrize("as_class", [0, 4])
def test_points_predicted_as_background_or_another_class_are_wrong_class(as_class):
    batch = scene()
    out = perfect_outputs(batch)
    on = batch["instance_labels"][0] == 3
    keep = torch.nonzero(on)[:, 0][:4]  # 4 points keep the right class: a minority
    out["seg_logits"][0, :, on] = 0.0
    out["seg_logits"][0, as_class, on] = 8.0
    out["seg_logits"][0, :, keep] = 0.0
    out["seg_logits"][0, 5, keep] = 8.0
    r = diagnose(batch, out)[3]
    assert r.status == "wrong_class" and r.predicted_as == as_class
    assert r.class_fraction == pytest.approx(4 / r.n_points)


def test_two_objects_voting_for_one_centre_are_merged():
    batch = scene(classes=(6, 6, 5))
    out = perfect_outputs(batch)
    xyz = batch["cloud"][0, :, :3]
    both = (batch["instance_labels"][0] == 1) | (batch["instance_labels"][0] == 2)
    mid = 0.5 * (batch["gt_sRT"][0, 0, :3, 3] + batch["gt_sRT"][0, 1, :3, 3])
    out["ctr_offsets"][0, both] = xyz[both] - mid  # one centre mode between them
    # Every corner vote of the merged instance names object 1's corners: its box is object 1's.
    p = torch.nonzero(batch["instance_labels"][0] == 1)[0, 0]
    corners1 = xyz[p][None] - batch["kp_offsets"][0, p]  # (8, 3)
    out["kp_offsets"][0, both] = xyz[both][:, None, :] - corners1[None]
    recs = diagnose(batch, out)
    assert recs[1].status == MATCHED and recs[1].iou_exact > 0.99
    assert recs[2].status == "merged" and recs[2].merged_with == 1
    assert recs[3].status == MATCHED


def test_degenerate_corner_votes_are_dropped_with_the_votings_reason():
    batch = scene()
    out = perfect_outputs(batch)
    on = batch["instance_labels"][0] == 1
    xyz = batch["cloud"][0, :, :3]
    out["kp_offsets"][0, on] = (xyz[on] - batch["gt_sRT"][0, 0, :3, 3])[:, None, :].expand(-1, 8, -1)
    recs = diagnose(batch, out)
    assert recs[1].status == "dropped" and "degenerate" in recs[1].drop_reason
    assert drop_reason_key(recs[1].drop_reason) == "degenerate_corners"
    assert recs[2].status == recs[3].status == MATCHED


def test_a_class_with_too_few_points_in_the_frame_is_dropped():
    """Object 2 keeps 12 points (>= min_points), 6 of them of its class: not wrong_class (half),
    but its class has 6 points in the frame, which the voting drops before clustering."""
    batch = scene()
    out = perfect_outputs(batch)
    inst = batch["instance_labels"][0].numpy().copy()
    on = np.flatnonzero(inst == 2)
    inst[on[12:]] = 0
    out["seg_logits"][0, :, on] = 0.0
    out["seg_logits"][0, 0, on] = 8.0
    out["seg_logits"][0, 0, on[:6]] = 0.0
    out["seg_logits"][0, 3, on[:6]] = 8.0
    r = diagnose(batch, out, inst)[2]
    assert r.n_points == 12 and r.class_fraction == 0.5
    assert r.status == "dropped" and drop_reason_key(r.drop_reason) == "class_too_few_points"


def test_corner_votes_30cm_off_give_a_bad_box_with_its_translation_error():
    batch = scene()
    out = perfect_outputs(batch)
    on = batch["instance_labels"][0] == 2
    out["kp_offsets"][0, on] -= torch.tensor([0.3, 0.0, 0.0])  # votes = point - offset: corners 30 cm to +x
    r = diagnose(batch, out)[2]
    assert r.status == "bad_box" and r.detection is not None
    assert r.trans_cm == pytest.approx(30.0, abs=0.5)
    assert r.iou_exact == 0.0


# --------------------------------------------------------------------------- decision table


def _label(iid, cls, t, ext=(0.1, 0.1, 0.1), hv=True):
    s = float(np.linalg.norm(ext))
    return InstanceLabel(iid, cls, "", make_sRT(np.eye(3), t, s), np.asarray(ext) / s, handle_visible=hv)


def test_decision_table_unclustered_outscored_bad_box_and_shared_matches():
    """diagnose_points alone: hand-made candidates and detections."""
    gt = [_label(1, 6, [0, 0, 1]), _label(2, 6, [0.5, 0, 1]), _label(3, 6, [-0.5, 0, 1]), _label(4, 6, [0, 0.5, 1])]
    inst = np.repeat([1, 2, 3, 4], 20)
    cls = np.full(80, 6)
    cands = [
        Candidate(6, np.arange(0, 5), np.array([0.0, 0, 1])),  # object 1: 5 points clustered, 15 unassigned
        Candidate(6, np.arange(20, 40), np.array([0.5, 0, 1]), detection=None),  # object 2: voted, filtered out
        Candidate(6, np.arange(40, 60), np.array([-0.5, 0, 1]), detection=0),  # object 3: its box is elsewhere
        Candidate(6, np.arange(60, 80), np.array([0.0, 0.5, 1]), detection=1),
    ]
    far = _label(0, 6, [3.0, 0, 1])
    dets = [(6, far.sRT, far.scales), (6, gt[3].sRT, gt[3].scales)]
    recs = {r.instance_id: r for r in diagnose_points(gt, inst, cls, cands, dets, min_points=10)}
    assert recs[1].status == "unclustered"
    assert recs[2].status == "outscored"
    assert recs[3].status == "bad_box" and recs[3].detection == 0 and recs[3].trans_cm == pytest.approx(350.0)
    assert recs[4].status == MATCHED and recs[4].detection == 1 and not recs[4].shared
    # One big detection overlapping two objects: both match it, both are marked shared.
    big = _label(0, 6, [0.25, 0, 1], ext=(0.8, 0.1, 0.1))
    recs = diagnose_points(gt[:2], inst[:40], cls[:40], cands[:2], [(6, big.sRT, big.scales)], min_points=10)
    assert [(r.status, r.detection, r.shared) for r in recs] == [(MATCHED, 0, True), (MATCHED, 0, True)]


def test_merged_by_centre_needs_the_neighbours_points():
    """A candidate whose centre is nearer a neighbour merges only if it holds min_points of it."""
    gt = [_label(1, 6, [0, 0, 1]), _label(2, 6, [0.3, 0, 1])]
    inst = np.repeat([1, 2], 40)
    cls = np.full(80, 6)
    centre_near_2 = np.array([0.25, 0, 1])
    few = [Candidate(6, np.concatenate([np.arange(0, 40), np.arange(40, 45)]), centre_near_2, voted=False,
                     drop_reason="flat box: extents [0.1, 0.001, 0.1] m below min_extent 0.005")]
    r = diagnose_points(gt, inst, cls, few, [], min_points=10)[0]
    assert r.status == "dropped" and drop_reason_key(r.drop_reason) == "flat_box"
    many = [Candidate(6, np.concatenate([np.arange(0, 40), np.arange(40, 55)]), centre_near_2, voted=False,
                      drop_reason="x")]
    r1, r2 = diagnose_points(gt, inst, cls, many, [], min_points=10)
    assert r1.status == "merged" and r1.merged_with == 2
    assert r2.status == "unclustered"  # 25 of its 40 points are in no candidate


# --------------------------------------------------------------------------- figures


def test_matched_figures_per_axis_tilt_yaw_and_symmetric_width():
    """A mug predicted turned 30 deg about its up axis, tilted 10 deg, its x extent 0.8 of
    the truth and 2 cm off; the same box for a can (symmetric): x and z only as a width."""
    ext = np.array([0.10, 0.12, 0.08])
    s = float(np.linalg.norm(ext))
    gt_R = rot_x(-math.pi / 2)  # upright, seen from the side
    gt = make_sRT(gt_R, [0, 0, 0.8], s)
    pred_ext = ext * [0.8, 1.0, 1.0]
    ps = float(np.linalg.norm(pred_ext))
    pred = make_sRT(gt_R @ rot_x(math.radians(10)) @ rot_y(math.radians(30)), [0.02, 0, 0.8], ps)
    for cls, hv in ((6, True), (4, True), (6, False)):
        label = InstanceLabel(1, cls, "", gt, ext / s, handle_visible=hv)
        r = diagnose_points([label], np.ones(20, int), np.full(20, cls), [Candidate(cls, np.arange(20), None, 0)],
                            [(cls, pred, pred_ext / ps)], min_points=10)[0]
        assert r.status == MATCHED
        assert r.trans_cm == pytest.approx(2.0)
        assert r.extent_ratio[1] == pytest.approx(1.0)
        assert r.width_ratio == pytest.approx((0.8 * 0.10 + 0.08) / 0.18)
        assert r.tilt_deg == pytest.approx(10.0, abs=1e-6)
        assert 0 < r.iou_exact < 1 and r.iou_nocs > 0
        if cls == 6 and hv:
            assert r.extent_ratio[0] == pytest.approx(0.8) and r.extent_ratio[2] == pytest.approx(1.0)
            assert abs(r.yaw_deg) == pytest.approx(30.0, abs=0.6)  # the tilt moves the projected x a little
            assert not r.symmetric
        else:
            assert r.symmetric and np.isnan(r.extent_ratio[[0, 2]]).all() and np.isnan(r.yaw_deg)


def test_best_match_takes_the_highest_exact_iou_of_the_class():
    gt = _label(1, 6, [0, 0, 1])
    near, off, other = _label(0, 6, [0.02, 0, 1]), _label(0, 6, [0.06, 0, 1]), _label(0, 4, [0, 0, 1])
    cls = np.array([6, 4, 6])
    sRTs = np.stack([off.sRT, other.sRT, near.sRT])
    scales = np.stack([off.scales, other.scales, near.scales])
    idx, iou = best_match(6, gt.sRT, gt.scales, False, cls, sRTs, scales)
    assert idx == 2 and iou == pytest.approx(0.08 / 0.12)
    assert best_match(2, gt.sRT, gt.scales, False, cls, sRTs, scales) == (-1, 0.0)
    far = _label(0, 6, [0.5, 0, 1])
    assert best_match(6, gt.sRT, gt.scales, False, cls[:1], far.sRT[None], far.scales[None]) == (-1, 0.0)


# --------------------------------------------------------------------------- grouping


def test_camera_elevation_and_bands():
    assert camera_elevation_deg(look_at_opencv([0, 0, 0.9], [0, 0, 0])) == pytest.approx(90.0)
    el = math.radians(30)
    assert camera_elevation_deg(look_at_opencv([math.cos(el), 0, math.sin(el)], [0, 0, 0])) == pytest.approx(30.0)
    assert math.isnan(camera_elevation_deg(None))
    assert [elevation_band(e) for e in (90.0, 86.0, 80.0, 75.0, 61.0, 45.0, 20.0, 10.0, float("nan"))] == [
        "90 (top-down)", "90 (top-down)", "75-85", "75-85", "60-75", "40-60", "20-40", "below 20", "unknown"]


def _rec(status, cls=6, hv=True, yaw=float("nan"), el=90.0, **kw):
    r = ObjectRecord(frame="f", instance_id=1, class_id=cls, handle_visible=hv, symmetric=False, status=status,
                     elevation_deg=el, yaw_deg=yaw, **kw)
    return r


def test_summary_counts_every_reason_and_the_mug_figures():
    recs = [
        _rec(MATCHED, yaw=10.0, width_ratio=0.5, tilt_deg=4.0, trans_cm=1.0, iou_exact=0.5, iou_nocs=0.6,
             extent_ratio=np.array([0.4, 1.0, 0.6])),
        _rec(MATCHED, yaw=-40.0, width_ratio=0.7, tilt_deg=8.0, trans_cm=3.0, iou_exact=0.3, iou_nocs=0.4,
             extent_ratio=np.array([0.6, 1.2, 0.8]), el=50.0),
        _rec(MATCHED, hv=False, width_ratio=0.9, tilt_deg=6.0, trans_cm=2.0, iou_exact=0.4, iou_nocs=0.5, el=50.0),
        _rec("wrong_class", predicted_as=0),
        _rec("wrong_class", predicted_as=2, hv=False),
        _rec("dropped", drop_reason="fewer than min_points=10 points"),
        _rec("few_points", cls=4, el=30.0),
    ]
    s = summarize(recs)
    assert s["objects"] == 7 and sum(s["counts"].values()) == 7
    assert set(s["counts"]) == {MATCHED, *REASONS}
    assert s["counts"][MATCHED] == 3 and s["counts"]["wrong_class"] == 2 and s["counts"]["merged"] == 0
    assert s["matched_fraction"] == pytest.approx(3 / 7)
    assert s["median_extent_ratio"]["x"] == pytest.approx(0.5) and s["median_extent_ratio"]["width_xz"] == 0.7
    assert s["median_tilt_deg"] == 6.0 and s["median_trans_cm"] == 2.0 and s["median_abs_yaw_deg"] == 25.0
    assert s["wrong_class_as"] == {"background": 1, "bowl": 1}
    assert s["drop_reasons"] == {"instance_too_few_points": 1}
    assert s["handle_visible_mugs"] == 4
    assert s["handle_yaw_within_20_of_matched"] == 0.5 and s["handle_yaw_within_20_of_all"] == 0.25
    groups = group_records(recs)
    assert list(groups["class"]) == ["can", "mug"]
    assert list(groups["elevation"]) == ["90 (top-down)", "40-60", "20-40"]
    assert {k: len(v) for k, v in groups["mug_handle"].items()} == {"handle visible": 4, "handle hidden": 2}
    j = recs[2].to_json()
    assert j["yaw_deg"] is None and j["category"] == "mug" and j["elevation_band"] == "40-60"
