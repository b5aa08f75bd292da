"""VOC all-point average precision of a ranked list of detections.

The form NOCS uses (``compute_ap_from_matches_scores``): detections sorted by score, from
high to low; precision and recall after each one; the precision curve padded with 0 at both
ends and the recall curve with 0 and 1; precision replaced by its monotone envelope (the
maximum over all later ranks); AP = sum over recall steps of step width times precision.

Ties in score keep their input order (a stable sort). With ``num_gt == 0`` AP is undefined
and returned as NaN; callers decide what that means (see :mod:`posenet.metrics.protocol`).
"""

from __future__ import annotations

import numpy as np


def average_precision(matched: np.ndarray, scores: np.ndarray, num_gt: int) -> np.ndarray:
    """AP of detections with ``scores (N,)`` and true-positive flags ``matched (..., N)``.

    Leading dimensions of ``matched`` are independent thresholds sharing the ranking; the
    result has shape ``matched.shape[:-1]``. NaN where ``num_gt == 0``.
    """
    matched = np.asarray(matched, dtype=bool)
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 1 or matched.shape[-1:] != scores.shape:
        raise ValueError(f"`matched` (..., N) and `scores` (N,) disagree: {matched.shape} vs {scores.shape}")
    lead = matched.shape[:-1]
    if num_gt < 0:
        raise ValueError(f"`num_gt` must be >= 0, got {num_gt}")
    if num_gt == 0:
        return np.full(lead, np.nan)
    n = scores.shape[0]
    if n == 0:
        return np.zeros(lead)
    order = np.argsort(-scores, kind="stable")
    tp = np.cumsum(matched[..., order], axis=-1, dtype=np.float64)
    precision = tp / np.arange(1, n + 1, dtype=np.float64)
    recall = tp / float(num_gt)
    zeros = np.zeros(lead + (1,))
    precision = np.concatenate([zeros, precision, zeros], axis=-1)
    recall = np.concatenate([zeros, recall, np.ones(lead + (1,))], axis=-1)
    envelope = np.maximum.accumulate(precision[..., ::-1], axis=-1)[..., ::-1]
    # Steps where the recall does not change contribute exactly 0, so no index selection.
    return np.sum((recall[..., 1:] - recall[..., :-1]) * envelope[..., 1:], axis=-1)
