"""Greedy one-to-one matching of detections to ground truth, as in NOCS's evaluation.

Both functions take the predictions of one class in one image already sorted by score (high
to low) and the ground truths of the same class, and match every threshold of a grid at
once. A prediction is matched to at most one ground truth and vice versa; an earlier (higher
scored) prediction picks first.

* By IoU (``compute_3d_matches``): the unmatched ground truth of highest IoU, if that IoU is
  strictly above the threshold. Ties in IoU go to the lower ground-truth index.
* By pose (``compute_match_from_degree_cm``): among unmatched ground truths within both the
  rotation (<= degrees) and the translation (<= cm) threshold, the one with the smallest
  ``degrees + cm``. Ties go to the lower index.

Results are index arrays with -1 for "unmatched".
"""

from __future__ import annotations

import numpy as np


def match_by_iou(iou: np.ndarray, thresholds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Greedy IoU matching. ``iou (K, M)``, ``thresholds (T,)`` -> ``pred_match (T, K)``, ``gt_match (T, M)``."""
    iou = np.asarray(iou, dtype=np.float64)
    thresholds = np.asarray(thresholds, dtype=np.float64)
    k, m = iou.shape
    t = len(thresholds)
    pred_match = np.full((t, k), -1, dtype=np.int64)
    gt_match = np.full((t, m), -1, dtype=np.int64)
    if k == 0 or m == 0:
        return pred_match, gt_match
    rows = np.arange(t)
    for i in range(k):
        cand = np.where(gt_match >= 0, -np.inf, iou[i][None, :])
        j = np.argmax(cand, axis=1)
        ok = cand[rows, j] > thresholds
        pred_match[ok, i] = j[ok]
        gt_match[rows[ok], j[ok]] = i
    return pred_match, gt_match


def match_by_pose(
    deg: np.ndarray, cm: np.ndarray, degree_thresholds: np.ndarray, shift_thresholds: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Greedy pose matching. ``deg, cm (K, M)`` -> ``pred_match (D, S, K)``, ``gt_match (D, S, M)``."""
    deg = np.asarray(deg, dtype=np.float64)
    cm = np.asarray(cm, dtype=np.float64)
    dth = np.asarray(degree_thresholds, dtype=np.float64)
    sth = np.asarray(shift_thresholds, dtype=np.float64)
    k, m = deg.shape
    nd, ns = len(dth), len(sth)
    pred_match = np.full((nd, ns, k), -1, dtype=np.int64)
    gt_match = np.full((nd, ns, m), -1, dtype=np.int64)
    if k == 0 or m == 0:
        return pred_match, gt_match
    cost = deg + cm
    di, si = np.meshgrid(np.arange(nd), np.arange(ns), indexing="ij")
    for i in range(k):
        ok = (deg[i][None, None, :] <= dth[:, None, None]) & (cm[i][None, None, :] <= sth[None, :, None])
        ok &= gt_match < 0
        cand = np.where(ok, cost[i][None, None, :], np.inf)
        j = np.argmin(cand, axis=2)
        found = np.take_along_axis(ok, j[..., None], axis=2)[..., 0]
        pred_match[found, i] = j[found]
        gt_match[di[found], si[found], j[found]] = i
    return pred_match, gt_match
