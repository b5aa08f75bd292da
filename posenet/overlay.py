"""Ground-truth and predicted 9-DoF boxes drawn into an image (training logs, notebooks, demo).

:func:`draw_box_overlay` projects each box's 12 edges (:data:`BOX_EDGES`, NOCS corner order)
with the camera intrinsics; ground truth in :data:`GT_COLOUR` (green), predictions in
:data:`PRED_COLOUR` (red). Numpy and OpenCV only.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from data.conventions import NOCS_CORNER_SIGNS, box_corners

BOX_EDGES: tuple[tuple[int, int], ...] = tuple(
    (i, j) for i in range(8) for j in range(i + 1, 8)
    if int(np.sum(NOCS_CORNER_SIGNS[i] != NOCS_CORNER_SIGNS[j])) == 1
)
"""The 12 edges of a box in NOCS corner order (corner pairs differing in one sign)."""

GT_COLOUR = (0, 200, 0)
PRED_COLOUR = (230, 40, 40)


def draw_box_overlay(
    rgb: np.ndarray,
    K: np.ndarray,
    gt: Sequence[tuple[np.ndarray, np.ndarray]],
    pred: Sequence[tuple[np.ndarray, np.ndarray]],
) -> np.ndarray:
    """A copy of ``rgb`` (H, W, 3) uint8 with boxes ``(sRT, scales)`` (camera frame)
    projected by ``K``: ground truth in green, predictions in red. Edges with a corner
    behind the camera are skipped."""
    img = np.ascontiguousarray(rgb.copy())
    for boxes, colour in ((gt, GT_COLOUR), (pred, PRED_COLOUR)):
        for sRT, scales in boxes:
            sRT = np.asarray(sRT, dtype=np.float64)
            corners = box_corners(scales) @ sRT[:3, :3].T + sRT[:3, 3]
            z = corners[:, 2]
            uv = (corners @ np.asarray(K, dtype=np.float64).T)[:, :2] / np.maximum(z, 1e-9)[:, None]
            for i, j in BOX_EDGES:
                if z[i] <= 1e-3 or z[j] <= 1e-3:
                    continue
                p, q = uv[i], uv[j]
                if not (np.isfinite(p).all() and np.isfinite(q).all()) or np.abs(np.r_[p, q]).max() > 1e5:
                    continue
                cv2.line(img, (int(round(p[0])), int(round(p[1]))), (int(round(q[0])), int(round(q[1]))),
                         colour, 1, cv2.LINE_AA)
    return img
