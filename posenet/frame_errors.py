"""Per ground-truth object of a set of result frames, the errors of its best-matching
prediction: the table behind the per-view and per-class figures of ``bench_views``.

:func:`matched_errors` pairs each ground-truth box with its best-IoU (exact) prediction of
the same class (:func:`posenet.diagnostics.best_match`) and reports, per object: rotation
(degrees, NOCS's symmetry rules), translation (cm) and scale errors, both IoUs, the camera's
elevation over the object, the up-axis error and its tilt towards the image top (degrees),
the yaw error about the true up axis (a mug's handle), and the predicted / true width.
Objects without a match get NaN errors.
"""

from __future__ import annotations

import numpy as np

from posenet.diagnostics import best_match, unit_vector, up_axis_error_deg, width_ratio, yaw_error_deg
from posenet.metrics import iou_3d_batch, pose_errors_batch, symmetric_mask


def matched_errors(frames) -> dict[str, np.ndarray]:
    """Per ground-truth object: errors of its best-IoU same-class prediction (NaN if none)."""
    rows: dict[str, list[float]] = {
        k: []
        for k in ("class_id", "handle_visible", "rot", "trans", "scale", "iou_exact", "iou_nocs", "elevation",
                  "up_err", "up_tilt", "yaw_err", "width_ratio")
    }
    for f in frames:
        sym = symmetric_mask(f.gt_class_ids, f.gt_handle_visibility if f.gt_handle_visibility is not None
                             else np.ones(f.num_gt, bool))
        for g in range(f.num_gt):
            hv = True if f.gt_handle_visibility is None else bool(f.gt_handle_visibility[g])
            rows["class_id"].append(float(f.gt_class_ids[g]))
            rows["handle_visible"].append(float(hv))
            p, best_iou = best_match(int(f.gt_class_ids[g]), f.gt_RTs[g], f.gt_scales[g], bool(sym[g]),
                                     f.pred_class_ids, f.pred_RTs, f.pred_scales)
            if p < 0:
                _unmatched(rows)
                continue
            nocs = iou_3d_batch(f.pred_RTs[p][None], f.pred_scales[p][None], f.gt_RTs[g][None], f.gt_scales[g][None],
                                mode="nocs", symmetric=bool(sym[g]))[0]
            err = pose_errors_batch(f.pred_RTs[p][None], f.gt_RTs[g][None], f.gt_class_ids[g:g + 1], hv,
                                    scales_pred=f.pred_scales[p][None], scales_gt=f.gt_scales[g][None])
            rows["rot"].append(float(err.rot_deg[0]))
            rows["trans"].append(float(err.trans_cm[0]))
            rows["scale"].append(float(err.scale_err[0]))
            rows["iou_exact"].append(best_iou)
            rows["iou_nocs"].append(float(nocs))
            up_gt, up_pred = unit_vector(f.gt_RTs[g][:3, 1]), unit_vector(f.pred_RTs[p][:3, 1])
            rows["elevation"].append(float(np.degrees(np.arcsin(np.clip(-up_gt[2], -1, 1)))))
            rows["up_err"].append(up_axis_error_deg(f.pred_RTs[p], f.gt_RTs[g]))
            rows["up_tilt"].append(
                float(np.degrees(np.arcsin(np.clip(-up_pred[1], -1, 1)) - np.arcsin(np.clip(-up_gt[1], -1, 1))))
            )
            # Yaw: the predicted x axis (a mug's handle) about the true up axis, off the true x.
            rows["yaw_err"].append(yaw_error_deg(f.pred_RTs[p], f.gt_RTs[g]))
            rows["width_ratio"].append(width_ratio(f.pred_RTs[p], f.pred_scales[p], f.gt_RTs[g], f.gt_scales[g]))
    return {k: np.asarray(v, float) for k, v in rows.items()}


def _unmatched(rows: dict[str, list[float]]) -> None:
    """NaN for every error of a ground-truth object without a matching prediction."""
    for k, v in rows.items():
        if k not in ("class_id", "handle_visible"):
            v.append(np.nan)
