"""Per-image pose results in NOCS form: the :class:`FrameResult` type and its files.

One result holds the ground truth and the predictions of one image, with NOCS's keys
(``hughw19/NOCS_CVPR2019`` writes one such dict per image as a pickle):

=========================  ===========  ==========================================================
key                        shape        meaning
=========================  ===========  ==========================================================
``gt_class_ids``           (M,)         class ids (1 bottle ... 6 mug, see data.conventions)
``gt_bboxes``              (M, 4)       2D boxes ``y1, x1, y2, x2`` in pixels (not used by the mAP)
``gt_RTs``                 (M, 4, 4)    ``sRT`` camera-from-normalised-canonical, metres
``gt_scales``              (M, 3)       box extents in the normalised canonical frame
``gt_handle_visibility``   (M,)         1 if a mug's handle is visible (others: ignored, 1)
``pred_class_ids``         (K,)         predicted class ids
``pred_bboxes``            (K, 4)       predicted 2D boxes (not used by the mAP)
``pred_scores``            (K,)         detection confidence, higher is better
``pred_RTs``               (K, 4, 4)    predicted ``sRT``
``pred_scales``            (K, 3)       predicted extents
``image_id``, ``image_path``            identification, free-form
=========================  ===========  ==========================================================

Files
-----
The project writes JSON (:func:`write_results_json`): a list of such objects, or a single
object per file like NOCS's per-image pickles. Numbers are written with full float64
precision. NOCS pickles are read only on explicit request (``trust_pickle=True``, the
``--trust-pickle`` flag): unpickling runs code chosen by whoever wrote the file.
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from data.atomic import write_json_atomic
from data.conventions import MUG_CLASS_ID
from data.jsonio import read_json
from posenet.metrics.checks import check_scales, check_shape, check_similarity

REQUIRED_KEYS: tuple[str, ...] = (
    "gt_class_ids",
    "gt_RTs",
    "gt_scales",
    "pred_class_ids",
    "pred_scores",
    "pred_RTs",
    "pred_scales",
)
OPTIONAL_KEYS: tuple[str, ...] = ("gt_handle_visibility", "gt_bboxes", "pred_bboxes", "image_id", "image_path")
NOCS_KEYS: tuple[str, ...] = (
    "image_id",
    "image_path",
    "gt_class_ids",
    "gt_bboxes",
    "gt_RTs",
    "gt_scales",
    "gt_handle_visibility",
    "pred_class_ids",
    "pred_bboxes",
    "pred_scores",
    "pred_RTs",
    "pred_scales",
)

PICKLE_WARNING = (
    "unpickling runs arbitrary code from the file; pass trust_pickle=True (CLI: --trust-pickle) "
    "only for result files you trust, or convert them to JSON"
)


@dataclass
class FrameResult:
    """Ground truth and predictions of one image (NOCS result form; see the module docstring).

    Arrays are validated and converted on construction (float64, int64 class ids); a bad
    field raises ``ValueError`` naming ``source`` and the field. ``gt_handle_visibility``
    may be omitted unless the frame has a mug (class 6), whose symmetry depends on it.
    """

    gt_class_ids: np.ndarray
    gt_RTs: np.ndarray
    gt_scales: np.ndarray
    pred_class_ids: np.ndarray
    pred_scores: np.ndarray
    pred_RTs: np.ndarray
    pred_scales: np.ndarray
    gt_handle_visibility: np.ndarray | None = None
    gt_bboxes: np.ndarray | None = None
    pred_bboxes: np.ndarray | None = None
    image_id: str | int | None = None
    image_path: str | None = None
    source: str = field(default="<FrameResult>", repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            self._validate()
        except ValueError as err:
            raise ValueError(f"{self.source}: {err}") from None

    @property
    def num_gt(self) -> int:
        return int(len(self.gt_class_ids))

    @property
    def num_pred(self) -> int:
        return int(len(self.pred_class_ids))

    def to_nocs_dict(self) -> dict[str, Any]:
        """A dict with NOCS's keys and numpy values (as NOCS's per-image pickles)."""
        return {
            "image_id": self.image_id,
            "image_path": self.image_path,
            "gt_class_ids": self.gt_class_ids.astype(np.int32),
            "gt_bboxes": self.gt_bboxes.copy(),
            "gt_RTs": self.gt_RTs.copy(),
            "gt_scales": self.gt_scales.copy(),
            "gt_handle_visibility": self.gt_handle_visibility.astype(np.int32),
            "pred_class_ids": self.pred_class_ids.astype(np.int32),
            "pred_bboxes": self.pred_bboxes.copy(),
            "pred_scores": self.pred_scores.copy(),
            "pred_RTs": self.pred_RTs.copy(),
            "pred_scales": self.pred_scales.copy(),
        }

    @classmethod
    def from_nocs_dict(cls, d: Mapping[str, Any], source: str = "<dict>") -> FrameResult:
        """Build from a mapping with NOCS's keys (numpy arrays, lists or torch tensors)."""
        if not isinstance(d, Mapping):
            raise ValueError(f"{source}: expected a mapping with NOCS result keys, got {type(d).__name__}")
        missing = [k for k in REQUIRED_KEYS if k not in d]
        if missing:
            raise ValueError(f"{source}: missing result keys {missing} (has {sorted(map(str, d))})")
        kwargs = {k: _to_numpy(d[k]) for k in REQUIRED_KEYS}
        for k in OPTIONAL_KEYS:
            if d.get(k) is not None:
                kwargs[k] = _to_numpy(d[k]) if k not in ("image_id", "image_path") else _plain(d[k])
        return cls(**kwargs, source=source)

    def to_json_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (lists of floats/ints) with NOCS's keys."""
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.to_nocs_dict().items()}

    # ------------------------------------------------------------------ validation

    def _validate(self) -> None:
        gt_ids = _class_ids(self.gt_class_ids, "gt_class_ids")
        pred_ids = _class_ids(self.pred_class_ids, "pred_class_ids")
        m, k = len(gt_ids), len(pred_ids)
        self.gt_class_ids, self.pred_class_ids = gt_ids, pred_ids
        self.gt_RTs = check_similarity(_rows(self.gt_RTs, (4, 4)), "gt_RTs", batched=True)
        self.gt_scales = check_scales(_rows(self.gt_scales, (3,)), "gt_scales", batched=True)
        self.pred_RTs = check_similarity(_rows(self.pred_RTs, (4, 4)), "pred_RTs", batched=True)
        self.pred_scales = check_scales(_rows(self.pred_scales, (3,)), "pred_scales", batched=True)
        self.pred_scores = check_shape(_rows(self.pred_scores, ()), (), "pred_scores", batched=True)
        if self.gt_handle_visibility is None:
            if np.any(gt_ids == MUG_CLASS_ID):
                raise ValueError(
                    "`gt_handle_visibility` is required for frames with mugs (class 6): "
                    "it decides whether the mug counts as symmetric"
                )
            self.gt_handle_visibility = np.ones(m, dtype=np.int64)
        hv = check_shape(_rows(self.gt_handle_visibility, ()), (), "gt_handle_visibility", batched=True)
        self.gt_handle_visibility = (hv != 0).astype(np.int64)
        self.gt_bboxes = np.zeros((m, 4)) if self.gt_bboxes is None else self.gt_bboxes
        self.pred_bboxes = np.zeros((k, 4)) if self.pred_bboxes is None else self.pred_bboxes
        self.gt_bboxes = check_shape(_rows(self.gt_bboxes, (4,)), (4,), "gt_bboxes", batched=True)
        self.pred_bboxes = check_shape(_rows(self.pred_bboxes, (4,)), (4,), "pred_bboxes", batched=True)
        lengths = {
            "gt_class_ids": m,
            "gt_RTs": len(self.gt_RTs),
            "gt_scales": len(self.gt_scales),
            "gt_handle_visibility": len(self.gt_handle_visibility),
            "gt_bboxes": len(self.gt_bboxes),
        }
        if len(set(lengths.values())) > 1:
            raise ValueError(f"ground-truth fields disagree on the number of objects: {lengths}")
        lengths = {
            "pred_class_ids": k,
            "pred_scores": len(self.pred_scores),
            "pred_RTs": len(self.pred_RTs),
            "pred_scales": len(self.pred_scales),
            "pred_bboxes": len(self.pred_bboxes),
        }
        if len(set(lengths.values())) > 1:
            raise ValueError(f"prediction fields disagree on the number of detections: {lengths}")


# --------------------------------------------------------------------------- files


def write_results_json(path: str | os.PathLike[str], frames: Sequence[FrameResult]) -> Path:
    """Write ``frames`` to ``path`` as a JSON list of NOCS-keyed objects, atomically."""
    return write_json_atomic(path, [f.to_json_dict() for f in frames], indent=None)


def write_frame_json(path: str | os.PathLike[str], frame: FrameResult) -> Path:
    """Write one frame as a single JSON object (the JSON twin of a NOCS per-image pickle)."""
    return write_json_atomic(path, frame.to_json_dict(), indent=None)


def read_results_json(path: str | os.PathLike[str]) -> list[FrameResult]:
    """Frames of a JSON file holding one NOCS-keyed object, a list of them, or ``{"frames": [...]}``."""
    path = Path(path)
    return _frames_from_object(read_json(path, "pose results"), str(path))


def read_nocs_pickle(path: str | os.PathLike[str], *, trust_pickle: bool = False) -> list[FrameResult]:
    """Frames of a NOCS result pickle (one dict per file, or a list of dicts).

    Refuses with ``PermissionError`` unless ``trust_pickle`` is True, because unpickling
    executes code from the file.
    """
    path = Path(path)
    if not trust_pickle:
        raise PermissionError(f"refusing to read pickle {path}: {PICKLE_WARNING}")
    with open(path, "rb") as f:
        obj = pickle.load(f, encoding="latin1")  # noqa: S301 - trusted by the caller; latin1 reads Python 2 numpy pickles
    return _frames_from_object(obj, str(path))


def load_results(
    paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]], *, trust_pickle: bool = False
) -> list[FrameResult]:
    """Frames from JSON files, pickles (with ``trust_pickle``) and folders of them, in path order.

    A folder contributes its ``*.json`` files (and ``*.pkl`` files with ``trust_pickle``;
    without it a folder of pickles is an error that says so), sorted by name, not recursing.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    frames: list[FrameResult] = []
    for p in map(Path, paths):
        if p.is_dir():
            files = sorted(p.glob("*.json"))
            pickles = sorted(p.glob("*.pkl"))
            if pickles and not trust_pickle:
                raise PermissionError(f"{p} holds {len(pickles)} pickle file(s), not read: {PICKLE_WARNING}")
            files = sorted(files + pickles)
            if not files:
                raise FileNotFoundError(f"{p}: no result files (*.json{', *.pkl' if trust_pickle else ''})")
        elif p.is_file():
            files = [p]
        else:
            raise FileNotFoundError(f"result path does not exist: {p}")
        for f in files:
            if f.suffix.lower() in (".pkl", ".pickle"):
                frames.extend(read_nocs_pickle(f, trust_pickle=trust_pickle))
            elif f.suffix.lower() == ".json":
                frames.extend(read_results_json(f))
            else:
                raise ValueError(f"{f}: unknown result file type {f.suffix!r} (expected .json or .pkl)")
    return frames


# --------------------------------------------------------------------------- helpers


def _frames_from_object(obj: Any, source: str) -> list[FrameResult]:
    if isinstance(obj, Mapping) and "frames" in obj and "gt_class_ids" not in obj:
        obj = obj["frames"]
    if isinstance(obj, Mapping):
        return [FrameResult.from_nocs_dict(obj, source=source)]
    if isinstance(obj, (list, tuple)):
        return [FrameResult.from_nocs_dict(d, source=f"{source}[{i}]") for i, d in enumerate(obj)]
    raise ValueError(f"{source}: expected a result object or a list of them, got {type(obj).__name__}")


def _to_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _plain(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    return x


def _rows(x: Any, tail: tuple[int, ...]) -> np.ndarray:
    """float64 array; an empty input (``[]``, shape (0,)) becomes ``(0, *tail)``."""
    arr = np.asarray(_to_numpy(x), dtype=np.float64)
    if arr.size == 0:
        return arr.reshape((0, *tail))
    return arr


def _class_ids(x: Any, name: str) -> np.ndarray:
    arr = np.asarray(_to_numpy(x))
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if arr.ndim != 1:
        raise ValueError(f"`{name}` must have shape (N,), got {arr.shape}")
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise ValueError(f"`{name}` must hold integer class ids, got {arr.tolist()}")
    elif arr.dtype.kind not in "iu":
        raise ValueError(f"`{name}` must hold integer class ids, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    if np.any(arr < 1):
        raise ValueError(f"`{name}` must be >= 1 (0 is background), got {arr[arr < 1][0]}")
    return arr
