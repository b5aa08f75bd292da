"""torchmetrics wrapper of the NOCS pose mAP: accumulate per-frame results, compute the table.

:class:`PoseMAP` only stores what the functional core needs and calls
:func:`posenet.metrics.protocol.compute_pose_map_modes` in ``compute``; the numbers are
therefore identical to those of ``python -m posenet evaluate`` on the same frames.

State and DDP
-------------
Every frame is stored as flat float64 rows: ground truth ``[class, handle_visible, sRT (16),
scales (3)]``, predictions ``[class, score, sRT (16), scales (3)]``, and its two counts
``[M, K]``. The three list states use ``dist_reduce_fx="cat"``: torchmetrics gathers each
rank's concatenated 1-D tensor (padding unequal lengths) and concatenates them in rank
order, the same order for all three, so the counts split the gathered rows back into
frames. Each list starts with an empty float64 tensor (re-added on ``reset``) so that a rank
that saw no frame still sends a float64 1-D tensor, not torchmetrics' float32 placeholder.
Frames seen by several ranks (a ``DistributedSampler`` padding the last batch) are counted
once per rank, as in every torchmetrics metric.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from posenet.metrics.iou3d import IOU_MODES
from posenet.metrics.protocol import (
    DEGREE_THRESHOLDS,
    IOU_POSE_THRESHOLD,
    IOU_THRESHOLDS,
    SHIFT_THRESHOLDS,
    PoseMAPResult,
    compute_pose_map_modes,
)
from posenet.metrics.results_io import FrameResult
from posenet.metrics.tables import REPORTED_METRICS, class_label, reported_values

_ROW = 21  # class + (handle visibility | score) + 16 sRT entries + 3 scales
_STATES = ("gt_rows", "pred_rows", "frame_counts")


class PoseMAP(Metric):
    """NOCS-protocol pose mAP (IoU25 ... 10°10cm) for one or several 3D IoU modes.

    Args:
        iou_modes: IoU definitions to evaluate, each of ``"exact"``, ``"nocs"``, ``"aabb"``
            (see :mod:`posenet.metrics.iou3d`).
        class_ids: classes to evaluate; ``None`` = those present in the ground truth.
        use_matches_for_pose: restrict pose matching to IoU matches at ``iou_pose_threshold``
            (NOCS and its successors do).
        iou_pose_threshold: that IoU threshold (0.1); must be on the IoU grid.
        per_class: also return every reported metric per class.
        iou_thresholds, degree_thresholds, shift_thresholds: grids (default: IoU 0..1 step
            0.01; degrees 0..60 step 1 plus 360; cm 0..10 step 0.5 plus 100). They must
            contain the reported thresholds.

    ``update(frames)`` takes a sequence of :class:`FrameResult` or NOCS-keyed mappings (numpy
    arrays or tensors). ``compute()`` returns ``{"<mode>/<metric>": tensor}`` with metric keys
    ``iou25, iou50, iou75, 5deg2cm, 5deg5cm, 10deg2cm, 10deg5cm, 10deg10cm`` (AP in [0, 1]),
    plus ``"<mode>/<metric>/<class>"`` with ``per_class``; the full curves of the last compute
    are kept in :attr:`results` (``{mode: PoseMAPResult}``).
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    gt_rows: list[torch.Tensor]
    pred_rows: list[torch.Tensor]
    frame_counts: list[torch.Tensor]

    def __init__(
        self,
        iou_modes: Sequence[str] = ("exact", "nocs"),
        class_ids: Sequence[int] | None = None,
        use_matches_for_pose: bool = True,
        iou_pose_threshold: float = IOU_POSE_THRESHOLD,
        per_class: bool = False,
        iou_thresholds: Sequence[float] | None = None,
        degree_thresholds: Sequence[float] | None = None,
        shift_thresholds: Sequence[float] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        if (
            isinstance(iou_modes, str)
            or not isinstance(iou_modes, Sequence)
            or len(iou_modes) == 0
            or any(m not in IOU_MODES for m in iou_modes)
        ):
            raise ValueError(
                f"Expected argument `iou_modes` to be a non-empty sequence of {IOU_MODES}, but got {iou_modes!r}"
            )
        if class_ids is not None and (
            isinstance(class_ids, str)
            or not isinstance(class_ids, Sequence)
            or any(isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 1 for c in class_ids)
        ):
            raise ValueError(
                f"Expected argument `class_ids` to be None or a sequence of integers >= 1, but got {class_ids!r}"
            )
        for name, value in (("use_matches_for_pose", use_matches_for_pose), ("per_class", per_class)):
            if not isinstance(value, bool):
                raise ValueError(f"Expected argument `{name}` to be a bool, but got {value!r}")
        self.iou_thresholds = _check_grid(iou_thresholds, IOU_THRESHOLDS, "iou_thresholds")
        self.degree_thresholds = _check_grid(degree_thresholds, DEGREE_THRESHOLDS, "degree_thresholds")
        self.shift_thresholds = _check_grid(shift_thresholds, SHIFT_THRESHOLDS, "shift_thresholds")
        if not isinstance(iou_pose_threshold, (int, float)) or not _on_grid(self.iou_thresholds, iou_pose_threshold):
            raise ValueError(
                "Expected argument `iou_pose_threshold` to be a number on the IoU grid, "
                f"but got {iou_pose_threshold!r}"
            )
        for m in REPORTED_METRICS:
            needed = [(self.iou_thresholds, m.iou)] if m.iou is not None else [
                (self.degree_thresholds, m.degrees),
                (self.shift_thresholds, m.cm),
            ]
            for grid, value in needed:
                if not _on_grid(grid, value):
                    raise ValueError(
                        f"Expected the threshold grids to contain the reported threshold {value:g} "
                        f"(for {m.label}), but got {grid.tolist()}"
                    )
        self.iou_modes = tuple(dict.fromkeys(iou_modes))
        self.class_ids = None if class_ids is None else tuple(int(c) for c in class_ids)
        self.use_matches_for_pose = use_matches_for_pose
        self.iou_pose_threshold = float(iou_pose_threshold)
        self.per_class = per_class
        self.results: dict[str, PoseMAPResult] = {}
        for name in _STATES:
            self.add_state(name, default=[], dist_reduce_fx="cat")
        self._seed_states()

    def update(self, frames: Sequence[FrameResult | Mapping[str, Any]] | FrameResult | Mapping[str, Any]) -> None:
        """Add per-frame results (ground truth and predictions of each image)."""
        if isinstance(frames, (FrameResult, Mapping)):
            frames = [frames]
        gt, pred, counts = [], [], []
        for i, f in enumerate(frames):
            if not isinstance(f, FrameResult):
                f = FrameResult.from_nocs_dict(f, source=f"PoseMAP.update frames[{i}]")
            gt.append(
                np.concatenate(
                    [f.gt_class_ids[:, None], f.gt_handle_visibility[:, None], f.gt_RTs.reshape(-1, 16), f.gt_scales],
                    axis=1,
                ).reshape(-1)
            )
            pred.append(
                np.concatenate(
                    [f.pred_class_ids[:, None], f.pred_scores[:, None], f.pred_RTs.reshape(-1, 16), f.pred_scales],
                    axis=1,
                ).reshape(-1)
            )
            counts.append([f.num_gt, f.num_pred])
        if not counts:
            return
        kw = {"dtype": torch.float64, "device": self.device}
        self.gt_rows.append(torch.as_tensor(np.concatenate(gt), **kw))
        self.pred_rows.append(torch.as_tensor(np.concatenate(pred), **kw))
        self.frame_counts.append(torch.as_tensor(np.asarray(counts, dtype=np.float64).reshape(-1), **kw))

    def compute(self) -> dict[str, torch.Tensor]:
        """Reported metrics per IoU mode (and per class with ``per_class``), as float64 tensors."""
        frames = self.frames()
        self.results = compute_pose_map_modes(
            frames,
            iou_modes=self.iou_modes,
            class_ids=self.class_ids,
            iou_thresholds=self.iou_thresholds,
            degree_thresholds=self.degree_thresholds,
            shift_thresholds=self.shift_thresholds,
            use_matches_for_pose=self.use_matches_for_pose,
            iou_pose_threshold=self.iou_pose_threshold,
            # A rank, a sanity check or a short validation may see no ground truth: NaN and a
            # warning there, as torchmetrics does, rather than a crash in the training loop.
            allow_no_ground_truth=True,
        )
        out: dict[str, torch.Tensor] = {}
        for mode, res in self.results.items():
            for key, value in reported_values(res).items():
                out[f"{mode}/{key}"] = torch.tensor(value, dtype=torch.float64)
            if self.per_class:
                for c in res.class_ids:
                    for key, value in reported_values(res, c).items():
                        out[f"{mode}/{key}/{class_label(c)}"] = torch.tensor(value, dtype=torch.float64)
        return out

    def frames(self) -> list[FrameResult]:
        """The accumulated frames, decoded from the (possibly synced) states."""
        gt = dim_zero_cat(self.gt_rows).detach().cpu().numpy().reshape(-1, _ROW)
        pred = dim_zero_cat(self.pred_rows).detach().cpu().numpy().reshape(-1, _ROW)
        counts = dim_zero_cat(self.frame_counts).detach().cpu().numpy().reshape(-1, 2).astype(np.int64)
        if counts[:, 0].sum() != len(gt) or counts[:, 1].sum() != len(pred):
            raise RuntimeError(
                f"PoseMAP state is inconsistent: counts give {counts.sum(axis=0).tolist()} objects, "
                f"rows hold {[len(gt), len(pred)]}"
            )
        g_end, p_end = np.cumsum(counts[:, 0]), np.cumsum(counts[:, 1])
        frames = []
        for i in range(len(counts)):
            g = gt[g_end[i] - counts[i, 0] : g_end[i]]
            p = pred[p_end[i] - counts[i, 1] : p_end[i]]
            frames.append(
                FrameResult(
                    gt_class_ids=g[:, 0].astype(np.int64),
                    gt_handle_visibility=g[:, 1].astype(np.int64),
                    gt_RTs=g[:, 2:18].reshape(-1, 4, 4),
                    gt_scales=g[:, 18:21],
                    pred_class_ids=p[:, 0].astype(np.int64),
                    pred_scores=p[:, 1],
                    pred_RTs=p[:, 2:18].reshape(-1, 4, 4),
                    pred_scales=p[:, 18:21],
                    source=f"PoseMAP frame {i}",
                )
            )
        return frames

    def reset(self) -> None:
        super().reset()
        self._seed_states()

    def _seed_states(self) -> None:
        for name in _STATES:
            getattr(self, name).append(torch.zeros(0, dtype=torch.float64, device=self.device))


def _check_grid(values: Sequence[float] | None, default: np.ndarray, name: str) -> np.ndarray:
    if values is None:
        return default.copy()
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.zeros((0,))
    if arr.ndim != 1 or len(arr) == 0 or not np.all(np.isfinite(arr)) or np.any(np.diff(arr) <= 0):
        raise ValueError(
            f"Expected argument `{name}` to be None or a strictly increasing sequence of finite numbers, "
            f"but got {values!r}"
        )
    return arr


def _on_grid(grid: np.ndarray, value: float) -> bool:
    return bool(np.any(np.isclose(grid, float(value), rtol=0.0, atol=1e-9)))
