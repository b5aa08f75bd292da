"""Rotation, translation and scale errors of a 9-DoF pose, with NOCS's symmetry rules.

Conventions (as NOCS's ``compute_RT_degree_cm_symmetry``):

* rotation ``R = sR / cbrt(det sR)`` of each ``sRT``;
* rotation error in degrees: ``arccos((tr(R_pred R_gt^T) - 1) / 2)``; for an object symmetric
  about its canonical y axis (bottle 1, bowl 2, can 4 always; mug 6 when its handle is not
  visible) the angle between the two y axes ``R_pred e_y`` and ``R_gt e_y``. Unlike NOCS the
  arccos arguments are clipped to [-1, 1], so rounding never turns a perfect pose into NaN;
* translation error in centimetres: ``100 * |t_pred - t_gt|`` (``t`` in metres, camera frame);
* scale error: the relative error of the metric box extents,
  ``|s_p scales_p - s_g scales_g| / |s_g scales_g|`` (Euclidean norms of the 3-vectors of
  extents in metres). Without ``scales`` the aspect ratios count as equal and this reduces to
  ``|s_p - s_g| / s_g``, the relative error of the box diagonal, since NOCS scales have unit
  norm. It is 0 for a perfect size, 1 for a size off by the full ground-truth size.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from data.conventions import ALWAYS_SYMMETRIC_CLASS_IDS, MUG_CLASS_ID
from posenet.metrics.checks import check_batch_lengths, check_scales, check_similarity


class PoseErrors(NamedTuple):
    """Errors of a predicted 9-DoF pose against the ground truth (scalars or (N,) arrays)."""

    rot_deg: np.ndarray | float
    """Rotation error in degrees, in [0, 180] (symmetric objects: angle of the y axes)."""
    trans_cm: np.ndarray | float
    """Distance between the box centres in centimetres."""
    scale_err: np.ndarray | float
    """Relative error of the metric box extents (dimensionless, >= 0)."""


def symmetric_mask(class_ids: np.ndarray, handle_visible: np.ndarray) -> np.ndarray:
    """(N,) bool: pose defined only up to a rotation about canonical y (NOCS's rule)."""
    class_ids = np.asarray(class_ids)
    sym = (class_ids == MUG_CLASS_ID) & ~np.asarray(handle_visible, dtype=bool)
    for c in ALWAYS_SYMMETRIC_CLASS_IDS:  # a loop of three compares beats np.isin on short arrays
        sym = sym | (class_ids == c)
    return sym


def pose_errors(
    sRT_pred: np.ndarray,
    sRT_gt: np.ndarray,
    class_id: int,
    handle_visible: bool = True,
    *,
    scales_pred: np.ndarray | None = None,
    scales_gt: np.ndarray | None = None,
) -> PoseErrors:
    """Errors of one prediction ``sRT_pred (4, 4)`` against ``sRT_gt (4, 4)`` of class ``class_id``.

    ``handle_visible`` matters for mugs only (a hidden handle makes the mug symmetric).
    Optional ``scales_*`` (3,) enter the scale error (see the module docstring).
    """
    sRT_pred = check_similarity(sRT_pred, "sRT_pred", batched=False)
    sRT_gt = check_similarity(sRT_gt, "sRT_gt", batched=False)
    sp = None if scales_pred is None else check_scales(scales_pred, "scales_pred", batched=False)[None]
    sg = None if scales_gt is None else check_scales(scales_gt, "scales_gt", batched=False)[None]
    cid = _check_class_ids(np.asarray([class_id]), "class_id")
    out = _errors(sRT_pred[None], sRT_gt[None], symmetric_mask(cid, [handle_visible]), sp, sg)
    return PoseErrors(*(float(v[0]) for v in out))


def pose_errors_batch(
    sRT_pred: np.ndarray,
    sRT_gt: np.ndarray,
    class_ids: np.ndarray,
    handle_visible: np.ndarray | bool = True,
    *,
    scales_pred: np.ndarray | None = None,
    scales_gt: np.ndarray | None = None,
) -> PoseErrors:
    """Errors (N,) of N pairs: ``sRT_* (N, 4, 4)``, ``class_ids (N,)``, ``handle_visible`` (N,) or bool."""
    sRT_pred = check_similarity(sRT_pred, "sRT_pred", batched=True)
    sRT_gt = check_similarity(sRT_gt, "sRT_gt", batched=True)
    n = check_batch_lengths(sRT_pred=sRT_pred, sRT_gt=sRT_gt)
    cid = _check_class_ids(np.broadcast_to(np.asarray(class_ids), (n,)), "class_ids")
    hv = np.broadcast_to(np.asarray(handle_visible, dtype=bool), (n,))
    sp = None if scales_pred is None else check_scales(scales_pred, "scales_pred", batched=True)
    sg = None if scales_gt is None else check_scales(scales_gt, "scales_gt", batched=True)
    if sp is not None:
        check_batch_lengths(sRT_pred=sRT_pred, scales_pred=sp)
    if sg is not None:
        check_batch_lengths(sRT_gt=sRT_gt, scales_gt=sg)
    return PoseErrors(*_errors(sRT_pred, sRT_gt, symmetric_mask(cid, hv), sp, sg))


def rotation_translation_matrix(
    sRT_pred: np.ndarray, sRT_gt: np.ndarray, gt_symmetric: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise errors of K predictions and M ground truths: (K, M) degrees and (K, M) cm.

    Inputs are already validated ``(K, 4, 4)``, ``(M, 4, 4)`` and ``gt_symmetric (M,)``; this is
    the inner loop of the mAP protocol, where NOCS decides symmetry by the ground truth.
    """
    Rp = _rotations(sRT_pred)
    Rg = _rotations(sRT_gt)
    cos_full = (np.einsum("kij,mij->km", Rp, Rg) - 1.0) / 2.0  # tr(Rp Rg^T) = sum(Rp * Rg)
    yp, yg = Rp[:, :, 1], Rg[:, :, 1]
    cos_y = (yp @ yg.T) / (np.linalg.norm(yp, axis=1)[:, None] * np.linalg.norm(yg, axis=1)[None, :])
    cos = np.where(np.asarray(gt_symmetric, bool)[None, :], cos_y, cos_full)
    deg = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    cm = 100.0 * np.linalg.norm(sRT_pred[:, None, :3, 3] - sRT_gt[None, :, :3, 3], axis=2)
    return deg, cm


# --------------------------------------------------------------------------- internals


def _rotations(sRT: np.ndarray) -> np.ndarray:
    sR = sRT[:, :3, :3]
    return sR / np.cbrt(np.linalg.det(sR))[:, None, None]


def _errors(sRT_pred, sRT_gt, symmetric, scales_pred, scales_gt):
    Rp, Rg = _rotations(sRT_pred), _rotations(sRT_gt)
    cos_full = (np.einsum("nij,nij->n", Rp, Rg) - 1.0) / 2.0
    yp, yg = Rp[:, :, 1], Rg[:, :, 1]
    cos_y = np.einsum("ni,ni->n", yp, yg) / (np.linalg.norm(yp, axis=1) * np.linalg.norm(yg, axis=1))
    rot = np.degrees(np.arccos(np.clip(np.where(symmetric, cos_y, cos_full), -1.0, 1.0)))
    trans = 100.0 * np.linalg.norm(sRT_pred[:, :3, 3] - sRT_gt[:, :3, 3], axis=1)
    s_p = np.cbrt(np.linalg.det(sRT_pred[:, :3, :3]))
    s_g = np.cbrt(np.linalg.det(sRT_gt[:, :3, :3]))
    if (scales_pred is None) != (scales_gt is None):
        raise ValueError("give both `scales_pred` and `scales_gt` or neither")
    if scales_pred is None:
        scale = np.abs(s_p - s_g) / s_g
    else:
        ext_p, ext_g = s_p[:, None] * scales_pred, s_g[:, None] * scales_gt
        norm_g = np.linalg.norm(ext_g, axis=1)
        if np.any(norm_g <= 0):
            i = int(np.argmin(norm_g))
            raise ValueError(f"`scales_gt[{i}]` is all zero: the scale error is undefined")
        scale = np.linalg.norm(ext_p - ext_g, axis=1) / norm_g
    return rot, trans, scale


def _check_class_ids(class_ids: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(class_ids)
    if arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
        arr = arr.astype(np.int64)
    if arr.dtype.kind not in "iu":
        raise ValueError(f"`{name}` must hold integer class ids, got dtype {arr.dtype}")
    if np.any(arr < 1):
        raise ValueError(f"`{name}` must be >= 1 (0 is background), got {arr[arr < 1][0]}")
    return arr
