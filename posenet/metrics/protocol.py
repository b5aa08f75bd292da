"""The NOCS evaluation protocol: per-class AP over IoU and pose threshold grids, and their mean.

What :func:`compute_pose_map` does, following NOCS's ``compute_degree_cm_mAP`` with
``use_matches_for_pose=True`` as NOCS and its successors report:

1. For each image and each evaluated class, the predictions of that class are sorted by
   score (stable: ties keep their order in the file) and matched greedily to the ground
   truths of that class by 3D IoU, for every IoU threshold, a match needing IoU strictly
   above it (:func:`posenet.metrics.matching.match_by_iou`). Symmetric objects use the
   maximum IoU over box 1 (the prediction) rotated about its y axis.
2. Pose matching (:func:`posenet.metrics.matching.match_by_pose`) for every pair of a degree
   and a cm threshold, a match needing both errors at or below them. With
   ``use_matches_for_pose`` (default), only the predictions and ground truths matched to each
   other at IoU ``iou_pose_threshold`` (0.1) take part, so the pose AP measures the pose of the
   objects that were detected, and its recall counts only those ground truths (NOCS's "Pose
   Only" numbers). Without it, all predictions and ground truths of the class take part.
3. Per class, the matches of all images are ranked by score and reduced to VOC all-point AP
   (:func:`posenet.metrics.ap.average_precision`).
4. mAP is the mean over the evaluated classes that have ground truth. A class without any
   ground-truth object has an undefined AP (NaN in the per-class arrays, "-" in tables) and
   is left out of the mean, so that evaluating on the tabletop subset (bottle, bowl, can,
   mug) does not drag the mean down with classes that never occur. NOCS averages over all
   six classes; on NOCS REAL-test every class occurs, so the two agree there. By default the
   evaluated classes are those that occur in the ground truth; predictions of other classes
   are ignored.
5. Nothing to evaluate is an error, not a table of NaN: no frames, or no ground-truth object
   in the evaluated classes, raises :class:`NoGroundTruthError` (a ``ValueError``). The
   torchmetrics wrapper passes ``allow_no_ground_truth=True`` (a validation rank or a sanity
   check may see none) and gets the undefined APs as NaN with a ``RuntimeWarning``.

Deviations from NOCS's code, all in corner cases: IoU and recall are float64 (NOCS stores
IoUs in float32), ties are broken deterministically as described above, and rotation-error
arccos arguments are clipped.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from data.conventions import CATEGORY_NAMES
from posenet.metrics.ap import average_precision
from posenet.metrics.iou3d import IOU_MODES, iou_3d_batch
from posenet.metrics.matching import match_by_iou, match_by_pose
from posenet.metrics.pose_errors import rotation_translation_matrix, symmetric_mask
from posenet.metrics.results_io import FrameResult

IOU_THRESHOLDS: np.ndarray = np.array([i / 100 for i in range(101)])
"""0, 0.01, ..., 1 (101 values)."""
DEGREE_THRESHOLDS: np.ndarray = np.array([float(d) for d in range(61)] + [360.0])
"""0, 1, ..., 60 degrees, then 360 ("any rotation")."""
SHIFT_THRESHOLDS: np.ndarray = np.array([i / 2 for i in range(21)] + [100.0])
"""0, 0.5, ..., 10 cm, then 100 ("any translation")."""
IOU_POSE_THRESHOLD = 0.1
"""IoU threshold whose matches restrict pose matching (NOCS and successors: 0.1)."""


class NoGroundTruthError(ValueError):
    """Nothing to evaluate: no frames, or no ground-truth object in the evaluated classes."""


@dataclass
class PoseMAPResult:
    """AP curves of one IoU mode. ``C`` classes, ``T`` IoU, ``D`` degree, ``S`` cm thresholds.

    ``iou_ap (C, T)`` and ``pose_ap (C, D, S)`` are in [0, 1], NaN for a class without
    ground truth; ``mean_*`` average over the classes that have ground truth.
    """

    iou_mode: str
    class_ids: tuple[int, ...]
    iou_thresholds: np.ndarray
    degree_thresholds: np.ndarray
    shift_thresholds: np.ndarray
    iou_ap: np.ndarray
    pose_ap: np.ndarray
    num_gt: np.ndarray
    num_pred: np.ndarray
    num_frames: int
    use_matches_for_pose: bool = True
    iou_pose_threshold: float = IOU_POSE_THRESHOLD

    @property
    def has_gt(self) -> np.ndarray:
        """(C,) bool: the class has at least one ground-truth object."""
        return np.asarray(self.num_gt) > 0

    @property
    def mean_iou_ap(self) -> np.ndarray:
        """(T,) mean IoU AP over the classes with ground truth (NaN if there are none)."""
        return _mean_over_classes(self.iou_ap, self.has_gt)

    @property
    def mean_pose_ap(self) -> np.ndarray:
        """(D, S) mean pose AP over the classes with ground truth (NaN if there are none)."""
        return _mean_over_classes(self.pose_ap, self.has_gt)

    def iou_ap_at(self, threshold: float, class_id: int | None = None) -> float:
        """AP at one IoU threshold of the grid, of ``class_id`` or the mean (None)."""
        t = _grid_index(self.iou_thresholds, threshold, "IoU threshold")
        return float((self.mean_iou_ap if class_id is None else self.iou_ap[self._class_row(class_id)])[t])

    def pose_ap_at(self, degrees: float, cm: float, class_id: int | None = None) -> float:
        """AP at one (degrees, cm) pair of the grids, of ``class_id`` or the mean (None)."""
        d = _grid_index(self.degree_thresholds, degrees, "degree threshold")
        s = _grid_index(self.shift_thresholds, cm, "cm threshold")
        src = self.mean_pose_ap if class_id is None else self.pose_ap[self._class_row(class_id)]
        return float(src[d, s])

    def _class_row(self, class_id: int) -> int:
        try:
            return self.class_ids.index(int(class_id))
        except ValueError:
            raise ValueError(f"class {class_id} was not evaluated; evaluated classes: {self.class_ids}") from None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN written as None)."""

        def clean(a: np.ndarray) -> Any:
            return np.where(np.isnan(a), None, a).tolist() if a.dtype.kind == "f" else a.tolist()

        return {
            "iou_mode": self.iou_mode,
            "class_ids": list(self.class_ids),
            "iou_thresholds": self.iou_thresholds.tolist(),
            "degree_thresholds": self.degree_thresholds.tolist(),
            "shift_thresholds": self.shift_thresholds.tolist(),
            "iou_ap": clean(np.asarray(self.iou_ap, dtype=float)),
            "pose_ap": clean(np.asarray(self.pose_ap, dtype=float)),
            "mean_iou_ap": clean(self.mean_iou_ap),
            "mean_pose_ap": clean(self.mean_pose_ap),
            "num_gt": np.asarray(self.num_gt).tolist(),
            "num_pred": np.asarray(self.num_pred).tolist(),
            "num_frames": self.num_frames,
            "use_matches_for_pose": self.use_matches_for_pose,
            "iou_pose_threshold": self.iou_pose_threshold,
        }


def compute_pose_map(
    frames: Iterable[FrameResult | Mapping[str, Any]],
    *,
    iou_mode: str = "exact",
    class_ids: Sequence[int] | None = None,
    iou_thresholds: Sequence[float] | np.ndarray | None = None,
    degree_thresholds: Sequence[float] | np.ndarray | None = None,
    shift_thresholds: Sequence[float] | np.ndarray | None = None,
    use_matches_for_pose: bool = True,
    iou_pose_threshold: float = IOU_POSE_THRESHOLD,
    allow_no_ground_truth: bool = False,
) -> PoseMAPResult:
    """IoU and pose AP curves of ``frames`` by the NOCS protocol (see the module docstring).

    ``frames`` are :class:`FrameResult` or NOCS-keyed mappings; grids default to
    :data:`IOU_THRESHOLDS`, :data:`DEGREE_THRESHOLDS` and :data:`SHIFT_THRESHOLDS`.
    Raises :class:`NoGroundTruthError` when ``frames`` is empty or holds no ground-truth
    object of the evaluated classes; with ``allow_no_ground_truth`` it warns instead and
    every AP is NaN.
    """
    return compute_pose_map_modes(
        frames,
        iou_modes=(iou_mode,),
        class_ids=class_ids,
        iou_thresholds=iou_thresholds,
        degree_thresholds=degree_thresholds,
        shift_thresholds=shift_thresholds,
        use_matches_for_pose=use_matches_for_pose,
        iou_pose_threshold=iou_pose_threshold,
        allow_no_ground_truth=allow_no_ground_truth,
    )[iou_mode]


def compute_pose_map_modes(
    frames: Iterable[FrameResult | Mapping[str, Any]],
    *,
    iou_modes: Sequence[str] = ("exact", "nocs"),
    class_ids: Sequence[int] | None = None,
    iou_thresholds: Sequence[float] | np.ndarray | None = None,
    degree_thresholds: Sequence[float] | np.ndarray | None = None,
    shift_thresholds: Sequence[float] | np.ndarray | None = None,
    use_matches_for_pose: bool = True,
    iou_pose_threshold: float = IOU_POSE_THRESHOLD,
    allow_no_ground_truth: bool = False,
) -> dict[str, PoseMAPResult]:
    """:func:`compute_pose_map` for several IoU modes at once: ``{mode: PoseMAPResult}``."""
    frames = [f if isinstance(f, FrameResult) else FrameResult.from_nocs_dict(f, f"frames[{i}]") for i, f in enumerate(frames)]
    modes = list(dict.fromkeys(iou_modes))
    for m in modes:
        if m not in IOU_MODES:
            raise ValueError(f"unknown IoU mode {m!r}; expected one of {IOU_MODES}")
    if not modes:
        raise ValueError("`iou_modes` must name at least one IoU mode")
    t_grid = _grid(iou_thresholds, IOU_THRESHOLDS, "iou_thresholds")
    d_grid = _grid(degree_thresholds, DEGREE_THRESHOLDS, "degree_thresholds")
    s_grid = _grid(shift_thresholds, SHIFT_THRESHOLDS, "shift_thresholds")
    pose_t = _grid_index(t_grid, iou_pose_threshold, "iou_pose_threshold") if use_matches_for_pose else -1
    if class_ids is None:
        present = set()
        for f in frames:
            present.update(int(c) for c in f.gt_class_ids)
        classes = tuple(sorted(present))
    else:
        classes = tuple(dict.fromkeys(int(c) for c in class_ids))
        if any(c < 1 for c in classes):
            raise ValueError(f"`class_ids` must be >= 1 (0 is background), got {classes}")

    groups = _class_groups(frames, classes)
    pair_iou = {m: _group_ious(frames, groups, m) for m in modes}
    num_gt = np.array([sum(len(g.gt) for g in groups if g.cls == c) for c in classes], dtype=np.int64)
    num_pred = np.array([sum(len(g.pred) for g in groups if g.cls == c) for c in classes], dtype=np.int64)
    if len(classes) == 0 or not np.any(num_gt > 0):
        if not frames:
            what = "no ground-truth object: no frames given"
        elif classes:
            names = ", ".join(CATEGORY_NAMES.get(c, str(c)) for c in classes)
            what = f"no ground-truth object of the evaluated classes ({names}) in {len(frames)} frame(s)"
        else:
            what = f"no ground-truth object in {len(frames)} frame(s)"
        if not allow_no_ground_truth:
            raise NoGroundTruthError(f"{what}: every AP would be undefined, nothing to evaluate")
        warnings.warn(f"{what}: every AP is undefined (NaN)", RuntimeWarning, stacklevel=2)
    results = {}
    for m in modes:
        iou_ap, pose_ap = _aps_for_mode(
            frames, groups, pair_iou[m], classes=classes, iou_grid=t_grid, degree_grid=d_grid, shift_grid=s_grid,
            pose_iou_index=pose_t, use_matches=use_matches_for_pose,
        )
        results[m] = PoseMAPResult(
            iou_mode=m,
            class_ids=classes,
            iou_thresholds=t_grid,
            degree_thresholds=d_grid,
            shift_thresholds=s_grid,
            iou_ap=iou_ap,
            pose_ap=pose_ap,
            num_gt=num_gt,
            num_pred=num_pred,
            num_frames=len(frames),
            use_matches_for_pose=use_matches_for_pose,
            iou_pose_threshold=float(iou_pose_threshold),
        )
    return results


# --------------------------------------------------------------------------- internals


@dataclass
class _Group:
    """Predictions (score-sorted indices) and ground truths of one class in one frame."""

    frame: int
    cls: int
    pred: np.ndarray
    gt: np.ndarray
    pair_start: int = 0


def _class_groups(frames: Sequence[FrameResult], classes: tuple[int, ...]) -> list[_Group]:
    groups = []
    for fi, f in enumerate(frames):
        for c in classes:
            pred = np.flatnonzero(f.pred_class_ids == c)
            pred = pred[np.argsort(-f.pred_scores[pred], kind="stable")]
            gt = np.flatnonzero(f.gt_class_ids == c)
            if len(pred) or len(gt):
                groups.append(_Group(fi, c, pred, gt))
    return groups


def _group_ious(frames: Sequence[FrameResult], groups: list[_Group], mode: str) -> np.ndarray:
    """IoU of every (prediction, ground truth) pair of every group, in one batched call."""
    sRT_p, sc_p, sRT_g, sc_g, sym = [], [], [], [], []
    start = 0
    for g in groups:
        g.pair_start = start
        if len(g.pred) == 0 or len(g.gt) == 0:
            continue
        f = frames[g.frame]
        pi, gi = np.repeat(g.pred, len(g.gt)), np.tile(g.gt, len(g.pred))
        sRT_p.append(f.pred_RTs[pi])
        sc_p.append(f.pred_scales[pi])
        sRT_g.append(f.gt_RTs[gi])
        sc_g.append(f.gt_scales[gi])
        sym.append(symmetric_mask(f.gt_class_ids[gi], f.gt_handle_visibility[gi]))
        start += len(pi)
    if start == 0:
        return np.zeros(0)
    return iou_3d_batch(
        np.concatenate(sRT_p),
        np.concatenate(sc_p),
        np.concatenate(sRT_g),
        np.concatenate(sc_g),
        mode=mode,
        symmetric=np.concatenate(sym),
    )


def _aps_for_mode(frames: Sequence[FrameResult], groups: list[_Group], pair_iou: np.ndarray, *,
                  classes: tuple[int, ...], iou_grid: np.ndarray, degree_grid: np.ndarray, shift_grid: np.ndarray,
                  pose_iou_index: int, use_matches: bool) -> tuple[np.ndarray, np.ndarray]:
    """(IoU AP (classes, IoU thresholds), pose AP (classes, degree thresholds, shift
    thresholds)) of one IoU mode.

    ``pair_iou`` holds every (prediction, ground truth) IoU of every group, flattened in
    group order (each group's block starts at ``_Group.pair_start``). Predictions match
    ground truths greedily by score at each IoU threshold of ``iou_grid``. With
    ``use_matches`` (NOCS's protocol), the pose errors are computed only between the
    predictions and ground truths matched at ``iou_grid[pose_iou_index]``; otherwise between
    all of them. A class without ground truth stays NaN (out of the mean); a class whose
    ground truth none matched at the pose IoU gets pose AP 0."""
    t_grid, d_grid, s_grid, pose_t = iou_grid, degree_grid, shift_grid, pose_iou_index
    nt, nd, ns = len(t_grid), len(d_grid), len(s_grid)
    per_class = {
        c: {"iou_tp": [], "iou_scores": [], "pose_tp": [], "pose_scores": [], "n_gt": 0, "n_gt_pose": 0}
        for c in classes
    }
    for g in groups:
        acc = per_class[g.cls]
        f = frames[g.frame]
        k, m = len(g.pred), len(g.gt)
        iou = pair_iou[g.pair_start : g.pair_start + k * m].reshape(k, m) if k and m else np.zeros((k, m))
        pred_match, gt_match = match_by_iou(iou, t_grid)
        scores = f.pred_scores[g.pred]
        acc["iou_tp"].append(pred_match >= 0)
        acc["iou_scores"].append(scores)
        acc["n_gt"] += m
        if use_matches:
            keep_p = pred_match[pose_t] >= 0
            keep_g = gt_match[pose_t] >= 0
        else:
            keep_p = np.ones(k, bool)
            keep_g = np.ones(m, bool)
        pp, gg = g.pred[keep_p], g.gt[keep_g]
        if len(pp) and len(gg):
            sym = symmetric_mask(f.gt_class_ids[gg], f.gt_handle_visibility[gg])
            deg, cm = rotation_translation_matrix(f.pred_RTs[pp], f.gt_RTs[gg], sym)
        else:
            deg = cm = np.zeros((len(pp), len(gg)))
        pose_pred_match, _ = match_by_pose(deg, cm, d_grid, s_grid)
        acc["pose_tp"].append(pose_pred_match >= 0)
        acc["pose_scores"].append(scores[keep_p])
        acc["n_gt_pose"] += len(gg)

    iou_ap = np.full((len(classes), nt), np.nan)
    pose_ap = np.full((len(classes), nd, ns), np.nan)
    for ci, c in enumerate(classes):
        acc = per_class[c]
        if acc["n_gt"] == 0:
            continue  # undefined: stays NaN and out of the mean
        tp = np.concatenate(acc["iou_tp"], axis=1) if acc["iou_tp"] else np.zeros((nt, 0), bool)
        sc = np.concatenate(acc["iou_scores"]) if acc["iou_scores"] else np.zeros(0)
        iou_ap[ci] = average_precision(tp, sc, acc["n_gt"])
        ptp = np.concatenate(acc["pose_tp"], axis=2) if acc["pose_tp"] else np.zeros((nd, ns, 0), bool)
        psc = np.concatenate(acc["pose_scores"]) if acc["pose_scores"] else np.zeros(0)
        if acc["n_gt_pose"] == 0:
            pose_ap[ci] = 0.0  # ground truth exists but none was detected at the pose IoU
        else:
            pose_ap[ci] = average_precision(ptp, psc, acc["n_gt_pose"])
    return iou_ap, pose_ap


def _mean_over_classes(ap: np.ndarray, has_gt: np.ndarray) -> np.ndarray:
    if not np.any(has_gt):
        return np.full(ap.shape[1:], np.nan)
    return ap[has_gt].mean(axis=0)


def _grid(values, default: np.ndarray, name: str) -> np.ndarray:
    if values is None:
        return default.copy()
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1 or len(arr) == 0 or not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` must be a non-empty 1-D sequence of finite numbers, got {values!r}")
    if np.any(np.diff(arr) <= 0):
        raise ValueError(f"`{name}` must be strictly increasing, got {arr.tolist()}")
    return arr


def _grid_index(grid: np.ndarray, value: float, what: str) -> int:
    hits = np.flatnonzero(np.isclose(grid, float(value), rtol=0.0, atol=1e-9))
    if len(hits) == 0:
        raise ValueError(f"{what} {value} is not on the grid {np.asarray(grid).tolist()}")
    return int(hits[0])
