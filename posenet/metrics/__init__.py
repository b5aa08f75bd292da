"""Pose metrics: functional core and torchmetrics wrappers.

Functional core (numpy, float64):

* :func:`iou_3d`, :func:`iou_3d_batch`: 3D IoU of NOCS boxes, ``mode="exact" | "nocs" | "aabb"``.
* :func:`pose_errors`, :func:`pose_errors_batch`: rotation (deg), translation (cm), scale error.
* :func:`match_by_iou`, :func:`match_by_pose`, :func:`average_precision`: the protocol's steps.
* :func:`compute_pose_map`, :func:`compute_pose_map_modes`: NOCS-protocol AP curves and mAP
  (:class:`NoGroundTruthError` when there is nothing to evaluate).
* :class:`FrameResult`, :func:`load_results`, :func:`write_results_json`: per-image results.
* :data:`REPORTED_METRICS`, :func:`summary_rows`, :func:`per_class_rows`: the table rows.

Wrapper: :class:`PoseMAP` (torchmetrics ``Metric``, DDP-safe).
"""

from posenet.metrics.ap import average_precision
from posenet.metrics.iou3d import IOU_MODES, SYMMETRY_STEPS, box_corners_batch, iou_3d, iou_3d_batch
from posenet.metrics.matching import match_by_iou, match_by_pose
from posenet.metrics.pose_errors import PoseErrors, pose_errors, pose_errors_batch, symmetric_mask
from posenet.metrics.protocol import (
    DEGREE_THRESHOLDS,
    IOU_POSE_THRESHOLD,
    IOU_THRESHOLDS,
    SHIFT_THRESHOLDS,
    NoGroundTruthError,
    PoseMAPResult,
    compute_pose_map,
    compute_pose_map_modes,
)
from posenet.metrics.results_io import (
    FrameResult,
    load_results,
    read_nocs_pickle,
    read_results_json,
    write_frame_json,
    write_results_json,
)
from posenet.metrics.tables import (
    REPORTED_METRICS,
    ReportedMetric,
    per_class_rows,
    reported_values,
    summary_rows,
)


def __getattr__(name: str):
    # PoseMAP pulls in torch and torchmetrics; import it only when asked for.
    if name == "PoseMAP":
        from posenet.metrics.pose_map import PoseMAP

        return PoseMAP
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "DEGREE_THRESHOLDS",
    "IOU_MODES",
    "IOU_POSE_THRESHOLD",
    "IOU_THRESHOLDS",
    "REPORTED_METRICS",
    "SHIFT_THRESHOLDS",
    "SYMMETRY_STEPS",
    "FrameResult",
    "NoGroundTruthError",
    "PoseErrors",
    "PoseMAP",
    "PoseMAPResult",
    "ReportedMetric",
    "average_precision",
    "box_corners_batch",
    "compute_pose_map",
    "compute_pose_map_modes",
    "iou_3d",
    "iou_3d_batch",
    "load_results",
    "match_by_iou",
    "match_by_pose",
    "per_class_rows",
    "pose_errors",
    "pose_errors_batch",
    "read_nocs_pickle",
    "read_results_json",
    "reported_values",
    "summary_rows",
    "symmetric_mask",
    "write_frame_json",
    "write_results_json",
]
