"""NOCS-protocol mAP: AP and matching known answers, and a slow literal reference as oracle."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data.conventions import make_sRT
from posenet.metrics import (
    FrameResult,
    NoGroundTruthError,
    average_precision,
    compute_pose_map,
    compute_pose_map_modes,
    iou_3d,
    match_by_iou,
    match_by_pose,
    pose_errors,
    reported_values,
)
from posenet.metrics.pose_errors import symmetric_mask

CLASSES = (1, 2, 3, 4, 6)
SMALL_IOU = [0.0, 0.1, 0.25, 0.5, 0.75, 0.9]
SMALL_DEG = [0.0, 5.0, 10.0, 20.0, 360.0]
SMALL_CM = [0.0, 2.0, 5.0, 10.0, 100.0]


# --------------------------------------------------------------------------- random result sets


def random_frames(seed: int, n_frames: int = 25, score_levels: int | None = None) -> list[FrameResult]:
    """Frames with noisy detections, misses, false positives, class confusions and empties."""
    rng = np.random.default_rng(seed)
    frames = []
    for f in range(n_frames):
        m = int(rng.integers(0, 5)) if f % 7 else 0  # every 7th frame has no ground truth
        gt_cls = rng.choice(CLASSES, m)
        gt_RT, gt_sc = [], []
        for _ in range(m):
            R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
            t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.6, 1.0)])
            sc = rng.uniform(0.3, 1.0, 3)
            gt_RT.append(make_sRT(R, t, rng.uniform(0.1, 0.25)))
            gt_sc.append(sc / np.linalg.norm(sc))
        pred_cls, pred_RT, pred_sc = [], [], []
        for i in [i for i in range(m) for _ in range(2 if rng.random() < 0.15 else 1)]:  # some twice
            if rng.random() < 0.15 or f % 11 == 5:  # missed (frame 5, 16: no predictions at all)
                continue
            s = np.cbrt(np.linalg.det(gt_RT[i][:3, :3]))
            noise = Rotation.from_rotvec(rng.normal(0, math.radians(rng.choice([2, 6, 15])), 3)).as_matrix()
            R = noise @ (gt_RT[i][:3, :3] / s)
            t = gt_RT[i][:3, 3] + rng.normal(0, rng.choice([0.005, 0.02, 0.05]), 3)
            pred_RT.append(make_sRT(R, t, s * rng.uniform(0.85, 1.15)))
            sc = gt_sc[i] * rng.uniform(0.8, 1.2, 3)
            pred_sc.append(sc / np.linalg.norm(sc))
            pred_cls.append(gt_cls[i] if rng.random() > 0.1 else rng.choice(CLASSES + (5,)))
        for _ in range(int(rng.integers(0, 3)) if f % 11 != 5 else 0):  # false positives
            R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
            t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.6, 1.0)])
            pred_RT.append(make_sRT(R, t, rng.uniform(0.1, 0.25)))
            sc = rng.uniform(0.3, 1.0, 3)
            pred_sc.append(sc / np.linalg.norm(sc))
            pred_cls.append(rng.choice(CLASSES + (5,)))  # class 5 never has ground truth
        k = len(pred_cls)
        scores = rng.uniform(0, 1, k)
        if score_levels:
            scores = np.round(scores * score_levels) / score_levels  # many ties
        frames.append(
            FrameResult(
                gt_class_ids=np.asarray(gt_cls, dtype=int),
                gt_RTs=np.asarray(gt_RT).reshape(m, 4, 4),
                gt_scales=np.asarray(gt_sc).reshape(m, 3),
                gt_handle_visibility=rng.integers(0, 2, m),
                pred_class_ids=np.asarray(pred_cls, dtype=int),
                pred_scores=scores,
                pred_RTs=np.asarray(pred_RT).reshape(k, 4, 4),
                pred_scales=np.asarray(pred_sc).reshape(k, 3),
                image_id=f,
            )
        )
    return frames


# --------------------------------------------------------------------------- slow literal reference


def ref_ap(pred_matched, scores, n_gt):
    """VOC all-point AP as NOCS computes it, with a stable ranking, loops and all."""
    if n_gt == 0:
        return float("nan")
    order = sorted(range(len(scores)), key=lambda i: -scores[i])
    matched = [pred_matched[i] for i in order]
    tp = np.cumsum(matched)
    precisions = tp / (np.arange(len(matched)) + 1)
    recalls = tp / n_gt
    precisions = np.concatenate([[0], precisions, [0]])
    recalls = np.concatenate([[0], recalls, [1]])
    for i in range(len(precisions) - 2, -1, -1):
        precisions[i] = max(precisions[i], precisions[i + 1])
    idx = np.where(recalls[:-1] != recalls[1:])[0] + 1
    return float(np.sum((recalls[idx] - recalls[idx - 1]) * precisions[idx]))


def ref_iou_match(ious, m, thr):
    """NOCS's compute_3d_matches loop for one threshold; ``ious[i][j]``, preds in score order."""
    k = len(ious)
    pred_match, gt_match = [-1] * k, [-1] * m
    for i in range(k):
        for j in sorted(range(m), key=lambda j: -ious[i][j]):
            if gt_match[j] > -1:
                continue
            if ious[i][j] < thr:
                break
            if ious[i][j] > thr:
                gt_match[j], pred_match[i] = i, j
                break
    return pred_match, gt_match


def ref_pose_match(errs, m, dthr, sthr):
    """NOCS's compute_match_from_degree_cm loop for one (degree, cm) pair."""
    k = len(errs)
    pred_match, gt_match = [-1] * k, [-1] * m
    for i in range(k):
        for j in sorted(range(m), key=lambda j: errs[i][j][0] + errs[i][j][1]):
            if gt_match[j] > -1:
                continue
            if errs[i][j][0] > dthr or errs[i][j][1] > sthr:
                continue
            gt_match[j], pred_match[i] = i, j
            break
    return pred_match, gt_match


def reference_map(frames, mode, iou_thr, deg_thr, cm_thr, use_matches=True, pose_iou=0.1, classes=None):
    """The whole protocol, one pair, one threshold, one class at a time."""
    if classes is None:
        classes = sorted({int(c) for f in frames for c in f.gt_class_ids})
    iou_ap = np.full((len(classes), len(iou_thr)), np.nan)
    pose_ap = np.full((len(classes), len(deg_thr), len(cm_thr)), np.nan)
    for ci, c in enumerate(classes):
        iou_m = {t: [] for t in range(len(iou_thr))}
        iou_s, n_gt = [], 0
        pose_m = {(d, s): [] for d in range(len(deg_thr)) for s in range(len(cm_thr))}
        pose_s, n_gt_pose = [], 0
        for f in frames:
            preds = [i for i in range(f.num_pred) if f.pred_class_ids[i] == c]
            preds = sorted(preds, key=lambda i: -f.pred_scores[i])
            gts = [j for j in range(f.num_gt) if f.gt_class_ids[j] == c]
            if not preds and not gts:
                continue
            sym = [bool(symmetric_mask([c], [f.gt_handle_visibility[j]])[0]) for j in gts]
            ious = [
                [iou_3d(f.pred_RTs[i], f.pred_scales[i], f.gt_RTs[j], f.gt_scales[j], mode=mode, symmetric=sym[b]) for b, j in enumerate(gts)]
                for i in preds
            ]
            n_gt += len(gts)
            iou_s += [f.pred_scores[i] for i in preds]
            matches = {}
            for t, thr in enumerate(iou_thr):
                pm, gm = ref_iou_match(ious, len(gts), thr)
                matches[thr] = (pm, gm)
                iou_m[t] += [p > -1 for p in pm]
            if use_matches:
                pm, gm = matches[pose_iou]
                p_pose = [i for a, i in enumerate(preds) if pm[a] > -1]
                g_pose = [j for b, j in enumerate(gts) if gm[b] > -1]
            else:
                p_pose, g_pose = preds, gts
            errs = [
                [
                    pose_errors(f.pred_RTs[i], f.gt_RTs[j], c, bool(f.gt_handle_visibility[j]))[:2]
                    for j in g_pose
                ]
                for i in p_pose
            ]
            n_gt_pose += len(g_pose)
            pose_s += [f.pred_scores[i] for i in p_pose]
            for d, dthr in enumerate(deg_thr):
                for s, sthr in enumerate(cm_thr):
                    pm, _ = ref_pose_match(errs, len(g_pose), dthr, sthr)
                    pose_m[(d, s)] += [p > -1 for p in pm]
        if n_gt == 0:
            continue
        for t in range(len(iou_thr)):
            iou_ap[ci, t] = ref_ap(iou_m[t], iou_s, n_gt)
        for (d, s), m in pose_m.items():
            pose_ap[ci, d, s] = 0.0 if n_gt_pose == 0 else ref_ap(m, pose_s, n_gt_pose)
    return classes, iou_ap, pose_ap


def assert_same(result, ref):
    classes, iou_ap, pose_ap = ref
    assert result.class_ids == tuple(classes)
    np.testing.assert_allclose(result.iou_ap, iou_ap, atol=1e-12)
    np.testing.assert_allclose(result.pose_ap, pose_ap, atol=1e-12)
    has = ~np.isnan(iou_ap[:, 0])
    np.testing.assert_allclose(result.mean_iou_ap, iou_ap[has].mean(0), atol=1e-12)
    np.testing.assert_allclose(result.mean_pose_ap, pose_ap[has].mean(0), atol=1e-12)


# --------------------------------------------------------------------------- known answers


def test_average_precision_known_values():
    # TP, FP, TP with 2 ground truths: P = 1, 1/2, 2/3 at R = 1/2, 1/2, 1 -> 1/2 + 1/2 * 2/3.
    assert average_precision([True, False, True], [0.9, 0.8, 0.7], 2) == pytest.approx(5 / 6, abs=1e-15)
    assert average_precision([True, True], [0.2, 0.9], 4) == pytest.approx(0.5, abs=1e-15)
    assert average_precision([False, True], [0.9, 0.1], 1) == pytest.approx(0.5, abs=1e-15)
    assert average_precision(np.zeros(0, bool), np.zeros(0), 3) == 0.0
    assert math.isnan(average_precision([True], [0.5], 0))
    # Ties keep their input order.
    assert average_precision([False, True], [0.5, 0.5], 1) == pytest.approx(0.5, abs=1e-15)
    assert average_precision([True, False], [0.5, 0.5], 1) == pytest.approx(1.0, abs=1e-15)
    # Leading dimensions are independent curves.
    np.testing.assert_allclose(
        average_precision(np.array([[True, False, True], [False, False, False]]), [0.9, 0.8, 0.7], 2), [5 / 6, 0.0]
    )


def test_iou_matching_is_greedy_and_strict():
    iou = np.array([[0.6, 0.7], [0.65, 0.2]])
    pm, gm = match_by_iou(iou, np.array([0.5, 0.6, 0.65, 0.7]))
    # Prediction 0 takes GT 1 (highest IoU) while 0.7 > thr; prediction 1 then gets GT 0
    # only while 0.65 > thr.
    np.testing.assert_array_equal(pm, [[1, 0], [1, 0], [1, -1], [-1, -1]])
    np.testing.assert_array_equal(gm, [[1, 0], [1, 0], [-1, 0], [-1, -1]])
    # Greedy, not optimal: the first prediction takes the GT the second one needed.
    pm, _ = match_by_iou(np.array([[0.8, 0.6], [0.7, 0.1]]), np.array([0.5]))
    np.testing.assert_array_equal(pm, [[0, -1]])
    pm, _ = match_by_iou(np.array([[0.5]]), np.array([0.49, 0.5, 0.51]))
    np.testing.assert_array_equal(pm[:, 0], [0, -1, -1])


def test_pose_matching_needs_both_thresholds_and_takes_smallest_sum():
    deg = np.array([[1.0, 3.0]])
    cm = np.array([[4.0, 1.0]])
    pm, _ = match_by_pose(deg, cm, np.array([2.0, 5.0]), np.array([2.0, 5.0]))
    # (2 deg, 2 cm): none; (2, 5): GT 0; (5, 2): GT 1; (5, 5): both fit and GT 1 wins by its
    # smaller degrees + cm (4 against 5) although GT 0 has the smaller rotation error.
    np.testing.assert_array_equal(pm[:, :, 0], [[-1, 0], [1, 1]])
    pm, _ = match_by_pose(np.array([[5.0]]), np.array([[2.0]]), np.array([5.0]), np.array([2.0]))
    assert pm[0, 0, 0] == 0  # thresholds are inclusive


def test_perfect_predictions_score_one():
    frames = random_frames(3)
    perfect = [
        FrameResult(
            gt_class_ids=f.gt_class_ids, gt_RTs=f.gt_RTs, gt_scales=f.gt_scales,
            gt_handle_visibility=f.gt_handle_visibility, pred_class_ids=f.gt_class_ids,
            pred_scores=np.linspace(1, 0.5, f.num_gt), pred_RTs=f.gt_RTs, pred_scales=f.gt_scales,
        )
        for f in frames
    ]
    for mode in ("exact", "nocs", "aabb"):
        values = reported_values(compute_pose_map(perfect, iou_mode=mode))
        for key, v in values.items():
            assert v == pytest.approx(1.0, abs=1e-12), (mode, key)


# --------------------------------------------------------------------------- against the reference


@pytest.mark.parametrize("seed,mode", [(0, "exact"), (1, "nocs"), (2, "aabb")])
def test_matches_reference_on_random_result_sets(seed, mode):
    frames = random_frames(seed)
    res = compute_pose_map(frames, iou_mode=mode, iou_thresholds=SMALL_IOU, degree_thresholds=SMALL_DEG, shift_thresholds=SMALL_CM)
    assert_same(res, reference_map(frames, mode, SMALL_IOU, SMALL_DEG, SMALL_CM))
    assert 0.05 < res.mean_iou_ap[2] < 0.999  # IoU25 is neither trivial nor perfect


def test_matches_reference_with_score_ties():
    frames = random_frames(4, score_levels=3)
    res = compute_pose_map(frames, iou_mode="exact", iou_thresholds=SMALL_IOU, degree_thresholds=SMALL_DEG, shift_thresholds=SMALL_CM)
    assert_same(res, reference_map(frames, "exact", SMALL_IOU, SMALL_DEG, SMALL_CM))


def test_matches_reference_without_iou_restriction_for_pose():
    frames = random_frames(5)
    res = compute_pose_map(
        frames, iou_mode="exact", iou_thresholds=SMALL_IOU, degree_thresholds=SMALL_DEG,
        shift_thresholds=SMALL_CM, use_matches_for_pose=False,
    )
    assert_same(res, reference_map(frames, "exact", SMALL_IOU, SMALL_DEG, SMALL_CM, use_matches=False))


def test_classes_without_ground_truth_are_nan_and_left_out_of_the_mean():
    frames = random_frames(6)
    res = compute_pose_map(
        frames, iou_mode="exact", class_ids=(1, 2, 3, 4, 5, 6),
        iou_thresholds=SMALL_IOU, degree_thresholds=SMALL_DEG, shift_thresholds=SMALL_CM,
    )
    ref = reference_map(frames, "exact", SMALL_IOU, SMALL_DEG, SMALL_CM, classes=[1, 2, 3, 4, 5, 6])
    assert_same(res, ref)
    row5 = res.class_ids.index(5)
    assert res.num_gt[row5] == 0 and res.num_pred[row5] > 0
    assert np.all(np.isnan(res.iou_ap[row5])) and np.all(np.isnan(res.pose_ap[row5]))
    assert np.all(np.isfinite(res.mean_iou_ap))
    # Default: only classes present in the ground truth are evaluated.
    assert 5 not in compute_pose_map(frames, iou_thresholds=SMALL_IOU, degree_thresholds=SMALL_DEG, shift_thresholds=SMALL_CM).class_ids


def test_empty_predictions_and_empty_ground_truth():
    frames = random_frames(7)
    no_pred = [
        FrameResult(
            gt_class_ids=f.gt_class_ids, gt_RTs=f.gt_RTs, gt_scales=f.gt_scales,
            gt_handle_visibility=f.gt_handle_visibility, pred_class_ids=[], pred_scores=[], pred_RTs=[], pred_scales=[],
        )
        for f in frames
    ]
    res = compute_pose_map(no_pred, iou_thresholds=SMALL_IOU, degree_thresholds=SMALL_DEG, shift_thresholds=SMALL_CM)
    assert np.all(res.iou_ap == 0.0) and np.all(res.pose_ap == 0.0)
    assert_same(res, reference_map(no_pred, "exact", SMALL_IOU, SMALL_DEG, SMALL_CM))
    no_gt = [
        FrameResult(
            gt_class_ids=[], gt_RTs=[], gt_scales=[], pred_class_ids=f.pred_class_ids,
            pred_scores=f.pred_scores, pred_RTs=f.pred_RTs, pred_scales=f.pred_scales,
        )
        for f in frames
    ]
    with pytest.raises(NoGroundTruthError, match=r"no ground-truth object of the evaluated classes \(bottle, bowl\) in 25 frame"):
        compute_pose_map(no_gt, class_ids=(1, 2))
    with pytest.raises(NoGroundTruthError, match="no ground-truth object in 25 frame"):
        compute_pose_map(no_gt)  # no class given and none in the ground truth
    # Ground truth only of classes not evaluated is no ground truth either.
    only_bottles = [f for f in frames if np.any(f.gt_class_ids == 1)]
    with pytest.raises(NoGroundTruthError, match=r"\(laptop\)"):
        compute_pose_map(only_bottles, class_ids=(5,))
    # The torchmetrics wrapper's opt-out: a warning and undefined (NaN) APs.
    with pytest.warns(RuntimeWarning, match="no ground-truth"):
        res = compute_pose_map(no_gt, class_ids=(1, 2), allow_no_ground_truth=True)
    assert np.all(np.isnan(res.iou_ap)) and np.all(np.isnan(res.mean_iou_ap))


def test_no_frames_is_an_error_not_nan():
    with pytest.raises(ValueError, match="no frames given") as caught:
        compute_pose_map([])
    assert isinstance(caught.value, NoGroundTruthError)
    with pytest.raises(NoGroundTruthError, match="no frames given"):
        compute_pose_map_modes([], iou_modes=("exact", "nocs"), class_ids=(1, 2, 4, 6))
    with pytest.warns(RuntimeWarning, match="no frames given"):
        res = compute_pose_map([], allow_no_ground_truth=True)
    assert res.num_frames == 0 and np.all(np.isnan(res.mean_iou_ap))


def test_full_default_grids_agree_with_reference_at_reported_thresholds():
    frames = random_frames(8, n_frames=15)
    results = compute_pose_map_modes(frames, iou_modes=("exact", "nocs"))
    for mode, res in results.items():
        assert res.iou_ap.shape[1] == 101 and res.pose_ap.shape[1:] == (62, 22)
        classes, iou_ap, pose_ap = reference_map(frames, mode, [0.1, 0.25, 0.5, 0.75], [5.0, 10.0], [2.0, 5.0, 10.0])
        has = ~np.isnan(iou_ap[:, 0])
        values = reported_values(res)
        expected = {
            "iou25": iou_ap[has, 1].mean(), "iou50": iou_ap[has, 2].mean(), "iou75": iou_ap[has, 3].mean(),
            "5deg2cm": pose_ap[has, 0, 0].mean(), "5deg5cm": pose_ap[has, 0, 1].mean(),
            "10deg2cm": pose_ap[has, 1, 0].mean(), "10deg5cm": pose_ap[has, 1, 1].mean(),
            "10deg10cm": pose_ap[has, 1, 2].mean(),
        }
        for key, v in expected.items():
            assert values[key] == pytest.approx(v, abs=1e-12), (mode, key)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert res.iou_ap_at(0.5, classes[0]) == pytest.approx(iou_ap[0, 2], abs=1e-12)


def test_bad_arguments():
    frames = random_frames(9, n_frames=3)
    with pytest.raises(ValueError, match="unknown IoU mode"):
        compute_pose_map(frames, iou_mode="obb")
    with pytest.raises(ValueError, match="not on the grid"):
        compute_pose_map(frames, iou_thresholds=[0.25, 0.5], iou_pose_threshold=0.1)
    with pytest.raises(ValueError, match="strictly increasing"):
        compute_pose_map(frames, degree_thresholds=[5, 5, 10])
    with pytest.raises(ValueError, match="background"):
        compute_pose_map(frames, class_ids=[0, 1])
    with pytest.raises(ValueError, match=r"frames\[0\].*pred_RTs"):
        compute_pose_map([{**frames[0].to_nocs_dict(), "pred_RTs": np.zeros((frames[0].num_pred, 4, 4))}])
