"""Failure anatomy: every ground-truth object of a frame, matched or why not, from the internals.

    from posenet.diagnostics import diagnose_frame
    records = diagnose_frame(predictor, frame)          # one ObjectRecord per GT object

:func:`diagnose_frame` runs the predictor exactly as :meth:`posenet.Predictor.predict` does
(same seeded point sample, network, voting, detections) and follows each ground-truth
object through it: which sampled points lie on it (the frame's instance mask sampled with
the cloud), how they were classified, which voting candidate took them, what the voting did
with that candidate, and how the resulting box compares with the truth.
:func:`diagnose_outputs` does the same from given network outputs (tests, GT-vote studies),
:func:`diagnose_points` from the voting's results alone.

Matching (as ``benchmarks.bench_views``): a GT object is **matched** to the detection of its
class with the highest exact 3D IoU, if that IoU is above 0 (:func:`best_match`). It is not
one-to-one: two GT objects may match one detection (``shared`` marks it).

Otherwise exactly one reason is given, the first of these that applies:

``few_points``
    Fewer than the voting's ``min_points`` sampled cloud points carry the object's GT
    instance label (occluded, small, far, or outside the depth range): no instance of it
    can survive the voting whatever the network predicts.
``wrong_class``
    Fewer than half of its sampled points are predicted as its class; ``predicted_as``
    is the commonest other prediction (0 = background).
``unclustered``
    Of its points predicted as its class, more were left unassigned by the centre mean
    shift (no mode within ``assign_radius`` of their centre votes) than went to any one
    candidate instance: the centre votes scatter.
``merged``
    The candidate holding most of its points (its *instance*) also holds at least
    ``min_points`` points of another GT object, and either more than half of that
    object's sampled points or a centre mode nearer that object's box centre than this
    one's: the centre clustering merged it with a neighbour (``merged_with`` = the
    neighbour's instance id). Whether the merged candidate then became a detection does
    not matter here.
``dropped``
    Its instance was rejected by the voting; ``drop_reason`` is the voting's own reason
    (:class:`posenet.voting.DroppedInstance`): too few points of the class in the whole
    frame, fewer than ``min_points`` points in the instance (its points split over several
    modes), degenerate (coincident or collinear) voted corners, a flat box below
    ``min_extent``, or a non-finite fit or score.
``outscored``
    Its instance was voted but the predictor returned no detection for it. The current
    :class:`~posenet.predictor.Predictor` has no score threshold, detection cap or
    suppression step (every voted instance becomes a ``Detection``), so this cannot occur
    today; it is checked so that a future filter stays accounted for.
``bad_box``
    A detection of its class holds its points, but no detection of its class overlaps its
    box (exact IoU 0): the corner votes or the box fit are off. The record keeps that
    detection's translation and extent errors.

Figures of a matched object (also filled for ``bad_box``, from the holding detection):

* ``extent_ratio``: predicted / true metric extent along canonical x, y, z (NOCS frame);
  for a symmetric object (bottle, bowl, can, a mug with its handle hidden) x and z are
  not told apart, so they are NaN and only ``width_ratio`` = (x + z) / (x + z true) counts;
* ``tilt_deg``: angle between the predicted and the true up axis (canonical y);
* ``yaw_deg``: signed angle about the true up axis from the true x axis (a mug's handle)
  to the predicted one projected off that axis; NaN for symmetric objects;
* ``trans_cm``: distance between the box centres; ``iou_exact``, ``iou_nocs``:
  :func:`posenet.metrics.iou_3d` (symmetric objects take the best rotation about y).

``elevation_deg`` is the camera's: the angle of its optical axis below the horizontal
(world z up, 90 = looking straight down), from the frame's ``camera_pose``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from data.conventions import CATEGORY_NAMES, MUG_CLASS_ID, is_symmetric
from posenet.metrics import iou_3d_batch

if TYPE_CHECKING:  # torch and the voting only where the network's outputs are diagnosed
    import torch

    from data.nocs_format import Frame, InstanceLabel
    from posenet.voting import DroppedInstance, VotedInstance, VotingConfig

MATCHED = "matched"
REASONS: tuple[str, ...] = ("few_points", "wrong_class", "unclustered", "merged", "dropped", "outscored", "bad_box")
"""Why a GT object has no match, in the order they are decided (see the module docstring)."""
STATUSES: tuple[str, ...] = (MATCHED, *REASONS)

ELEVATION_BANDS: tuple[tuple[str, float, float], ...] = (
    ("90 (top-down)", 85.0, 90.0),
    ("75-85", 75.0, 85.0),
    ("60-75", 60.0, 75.0),
    ("40-60", 40.0, 60.0),
    ("20-40", 20.0, 40.0),
    ("below 20", -90.0, 20.0),
)
"""Camera elevation bands (label, low, high) in degrees; a band holds low <= e < high (the
first one up to 90 inclusive)."""

YAW_OK_DEG = 20.0


# --------------------------------------------------------------------------- geometry


def unit_vector(v: np.ndarray) -> np.ndarray:
    """``v`` scaled to length 1 (float64)."""
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def metric_extents(sRT: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """(3,) metric box extents ``s * scales`` of a NOCS 9-DoF pose."""
    return np.asarray(scales, dtype=np.float64) * float(np.cbrt(np.linalg.det(np.asarray(sRT)[:3, :3])))


def up_axis_error_deg(pred_sRT: np.ndarray, gt_sRT: np.ndarray) -> float:
    """Angle (degrees) between the predicted and the true canonical y (up) axis."""
    a, b = unit_vector(np.asarray(pred_sRT)[:3, 1]), unit_vector(np.asarray(gt_sRT)[:3, 1])
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def yaw_error_deg(pred_sRT: np.ndarray, gt_sRT: np.ndarray) -> float:
    """Signed angle (degrees, in (-180, 180]) about the true up axis from the true canonical
    x axis (a mug's handle) to the predicted x axis projected off the true up axis."""
    up = unit_vector(np.asarray(gt_sRT)[:3, 1])
    x_gt, x_pred = unit_vector(np.asarray(gt_sRT)[:3, 0]), np.asarray(pred_sRT, dtype=np.float64)[:3, 0]
    x_pred = x_pred - (x_pred @ up) * up
    if np.linalg.norm(x_pred) < 1e-12:
        return float("nan")
    x_pred = unit_vector(x_pred)
    return float(np.degrees(np.arctan2(np.cross(x_gt, x_pred) @ up, x_gt @ x_pred)))


def width_ratio(pred_sRT: np.ndarray, pred_scales: np.ndarray, gt_sRT: np.ndarray, gt_scales: np.ndarray) -> float:
    """(x + z) predicted / (x + z) true metric extents: the box width, symmetric or not."""
    p, g = metric_extents(pred_sRT, pred_scales), metric_extents(gt_sRT, gt_scales)
    return float((p[0] + p[2]) / (g[0] + g[2]))


def best_match(gt_class_id: int, gt_sRT: np.ndarray, gt_scales: np.ndarray, symmetric: bool,
               pred_class_ids: np.ndarray, pred_sRTs: np.ndarray, pred_scales: np.ndarray) -> tuple[int, float]:
    """``(index, exact IoU)`` of the prediction of the GT object's class with the highest exact
    3D IoU, or ``(-1, 0.0)`` when no prediction of that class overlaps it (IoU 0)."""
    cand = np.flatnonzero(np.asarray(pred_class_ids) == gt_class_id)
    if cand.size == 0:
        return -1, 0.0
    n = cand.size
    exact = iou_3d_batch(np.asarray(pred_sRTs)[cand], np.asarray(pred_scales)[cand],
                         np.repeat(np.asarray(gt_sRT)[None], n, 0), np.repeat(np.asarray(gt_scales)[None], n, 0),
                         mode="exact", symmetric=bool(symmetric))
    best = int(np.argmax(exact))
    if exact[best] <= 0.0:
        return -1, 0.0
    return int(cand[best]), float(exact[best])


def camera_elevation_deg(camera_pose: np.ndarray | None) -> float:
    """Angle (degrees) of the optical axis below the horizontal of a ``T_world_from_cv`` pose
    (world z up; 90 = straight down); NaN without a pose."""
    if camera_pose is None:
        return float("nan")
    forward = unit_vector(np.asarray(camera_pose, dtype=np.float64)[:3, 2])
    return float(np.degrees(np.arcsin(np.clip(-forward[2], -1.0, 1.0))))


def elevation_band(elevation_deg: float) -> str:
    """Label of the :data:`ELEVATION_BANDS` band holding ``elevation_deg`` ("unknown" for NaN)."""
    if not math.isfinite(elevation_deg):
        return "unknown"
    for label, lo, hi in ELEVATION_BANDS:
        if lo <= elevation_deg < hi or (hi == 90.0 and elevation_deg >= hi):
            return label
    return "unknown"


# --------------------------------------------------------------------------- records


def _nan3() -> np.ndarray:
    return np.full(3, np.nan)


@dataclass
class ObjectRecord:
    """What became of one ground-truth object (see the module docstring for the fields)."""

    frame: str
    instance_id: int
    class_id: int
    handle_visible: bool
    symmetric: bool
    status: str
    n_points: int = 0
    """Sampled cloud points whose GT instance label is this object."""
    class_fraction: float = float("nan")
    """Fraction of those predicted as its class."""
    elevation_deg: float = float("nan")
    predicted_as: int | None = None
    merged_with: int | None = None
    drop_reason: str | None = None
    detection: int | None = None
    """Index (in the predictor's detection list) of the matched detection, or of the one
    holding its points for ``bad_box``."""
    shared: bool = False
    """Matched to a detection that is also another GT object's match."""
    iou_exact: float = float("nan")
    iou_nocs: float = float("nan")
    extent_ratio: np.ndarray = field(default_factory=_nan3)
    width_ratio: float = float("nan")
    tilt_deg: float = float("nan")
    yaw_deg: float = float("nan")
    trans_cm: float = float("nan")

    @property
    def matched(self) -> bool:
        return self.status == MATCHED

    @property
    def category(self) -> str:
        return CATEGORY_NAMES.get(self.class_id, str(self.class_id))

    @property
    def band(self) -> str:
        return elevation_band(self.elevation_deg)

    def to_json(self) -> dict[str, Any]:
        """Plain JSON types; NaN becomes None."""
        d = asdict(self)
        d["extent_ratio"] = [_json_float(v) for v in self.extent_ratio]
        for k, v in d.items():
            if isinstance(v, float):
                d[k] = _json_float(v)
        d["category"] = self.category
        d["elevation_band"] = self.band
        return d


def _json_float(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


@dataclass
class Candidate:
    """One candidate instance of the voting: a detection or a dropped candidate."""

    class_id: int
    point_indices: np.ndarray
    centre: np.ndarray | None
    detection: int | None = None
    """Index of its detection; None if dropped or filtered out by the predictor."""
    voted: bool = True
    drop_reason: str | None = None


def candidates_of(voted: Sequence[VotedInstance], dropped: Sequence[DroppedInstance],
                  detected: Sequence[int] | None = None) -> list[Candidate]:
    """The voting's candidates of one sample: its voted instances (in order; ``detected[k]``
    is the detection index of voted instance ``k`` or -1 when the predictor returned none,
    default one each) and its dropped candidates that carry point indices."""
    if detected is None:
        detected = list(range(len(voted)))
    if len(detected) != len(voted):
        raise ValueError(f"candidates_of: {len(detected)} detection indices for {len(voted)} voted instances")
    out = [Candidate(v.class_id, np.asarray(v.point_indices, dtype=np.int64), np.asarray(v.centre_vote, float),
                     detection=None if d < 0 else int(d)) for v, d in zip(voted, detected, strict=True)]
    for d in dropped:
        if d.point_indices is None:
            continue
        out.append(Candidate(d.class_id, np.asarray(d.point_indices, dtype=np.int64),
                             None if d.centre_vote is None else np.asarray(d.centre_vote, float),
                             voted=False, drop_reason=d.reason))
    return out


def diagnose_points(
    gt: Sequence[InstanceLabel],
    point_instance: np.ndarray,
    point_class: np.ndarray,
    candidates: Sequence[Candidate],
    detections: Sequence[tuple[int, np.ndarray, np.ndarray]],
    min_points: int,
    *,
    frame: str = "",
    elevation_deg: float = float("nan"),
) -> list[ObjectRecord]:
    """One :class:`ObjectRecord` per GT object from the voting's results.

    Args:
        gt: the frame's GT objects (instance id, class, ``sRT``, ``scales``, handle).
        point_instance: (N,) GT instance id of each sampled point (0 background).
        point_class: (N,) predicted class of each point (0 background).
        candidates: the voting's candidates (:func:`candidates_of`).
        detections: ``(class_id, sRT, scales)`` of each returned detection.
        min_points: the voting's ``min_points``.
    """
    point_instance = np.asarray(point_instance).reshape(-1)
    point_class = np.asarray(point_class).reshape(-1)
    n = point_instance.size
    if point_class.size != n:
        raise ValueError(f"diagnose_points: {point_class.size} predicted classes for {n} points")
    owner = np.full(n, -1, dtype=np.int64)
    for j, c in enumerate(candidates):
        owner[c.point_indices] = j
    det_cls = np.array([int(d[0]) for d in detections], dtype=np.int64)
    det_sRT = np.array([d[1] for d in detections], dtype=np.float64).reshape(-1, 4, 4)
    det_scales = np.array([d[2] for d in detections], dtype=np.float64).reshape(-1, 3)
    ids = [int(g.instance_id) for g in gt]
    centres = np.array([np.asarray(g.sRT, float)[:3, 3] for g in gt]).reshape(-1, 3)
    n_on = {i: int((point_instance == i).sum()) for i in ids}
    # held[j][i]: points of GT object i held by candidate j.
    held = [Counter(point_instance[c.point_indices].tolist()) for c in candidates]

    records = []
    for k, g in enumerate(gt):
        gid, cid = int(g.instance_id), int(g.class_id)
        sym = is_symmetric(cid, bool(g.handle_visible))
        rec = ObjectRecord(frame=frame, instance_id=gid, class_id=cid, handle_visible=bool(g.handle_visible),
                           symmetric=sym, status="", n_points=n_on[gid], elevation_deg=float(elevation_deg))
        on = point_instance == gid
        if rec.n_points:
            rec.class_fraction = float((point_class[on] == cid).mean())
        records.append(rec)
        idx, iou = best_match(cid, g.sRT, g.scales, sym, det_cls, det_sRT, det_scales)
        if idx >= 0:
            rec.status, rec.detection = MATCHED, idx
            _figures(rec, det_sRT[idx], det_scales[idx], g, sym, iou)
            continue
        if rec.n_points < min_points:
            rec.status = "few_points"
            continue
        if rec.class_fraction < 0.5:
            rec.status = "wrong_class"
            others = Counter(point_class[on & (point_class != cid)].tolist())
            rec.predicted_as = int(others.most_common(1)[0][0])
            continue
        mine = owner[on & (point_class == cid)]
        counts = Counter(mine.tolist())
        unassigned = counts.pop(-1, 0)
        if not counts or unassigned >= max(counts.values()):
            rec.status = "unclustered"
            continue
        j = max(counts, key=lambda m: (counts[m], -m))
        cand = candidates[j]
        neighbour = _merged_with(gid, k, cand, held[j], ids, centres, n_on, min_points)
        if neighbour is not None:
            rec.status, rec.merged_with = "merged", neighbour
            continue
        if not cand.voted:
            rec.status, rec.drop_reason = "dropped", cand.drop_reason
            continue
        if cand.detection is None:
            rec.status = "outscored"
            continue
        rec.status, rec.detection = "bad_box", cand.detection
        _figures(rec, det_sRT[cand.detection], det_scales[cand.detection], g, sym, 0.0)
    matched = Counter(r.detection for r in records if r.matched)
    for r in records:
        r.shared = r.matched and matched[r.detection] > 1
    return records


def _merged_with(gid: int, k: int, cand: Candidate, held: Counter, ids: list[int], centres: np.ndarray,
                 n_on: Mapping[int, int], min_points: int) -> int | None:
    """The neighbour GT object the candidate merged this one with (see ``merged``), or None."""
    nearest = None
    if cand.centre is not None and len(ids) > 1:
        nearest = ids[int(np.argmin(np.linalg.norm(centres - cand.centre, axis=1)))]
    best, best_n = None, 0
    for other in ids:
        if other == gid:
            continue
        h = held.get(other, 0)
        if h < min_points:
            continue
        if (2 * h > n_on[other] or other == nearest) and h > best_n:
            best, best_n = other, h
    return best


def _figures(rec: ObjectRecord, sRT: np.ndarray, scales: np.ndarray, g: InstanceLabel, sym: bool, iou: float) -> None:
    gt_sRT, gt_scales = np.asarray(g.sRT, float), np.asarray(g.scales, float)
    rec.iou_exact = float(iou)
    rec.iou_nocs = float(iou_3d_batch(sRT[None], scales[None], gt_sRT[None], gt_scales[None], mode="nocs",
                                      symmetric=sym)[0])
    ratio = metric_extents(sRT, scales) / metric_extents(gt_sRT, gt_scales)
    if sym:
        ratio[[0, 2]] = np.nan
    rec.extent_ratio = ratio
    rec.width_ratio = width_ratio(sRT, scales, gt_sRT, gt_scales)
    rec.tilt_deg = up_axis_error_deg(sRT, gt_sRT)
    rec.yaw_deg = float("nan") if sym else yaw_error_deg(sRT, gt_sRT)
    rec.trans_cm = float(100.0 * np.linalg.norm(sRT[:3, 3] - gt_sRT[:3, 3]))


# --------------------------------------------------------------------------- from outputs / frames


def point_classes(outputs: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """(B, N) predicted classes, exactly as :func:`posenet.voting.vote_poses` takes them."""
    import torch

    return torch.softmax(outputs["seg_logits"].float(), dim=1).max(1)[1]


def diagnose_outputs(
    outputs: Mapping[str, torch.Tensor],
    cloud_xyz: torch.Tensor,
    point_instance: np.ndarray,
    gt: Sequence[InstanceLabel],
    voting: VotingConfig | None = None,
    *,
    frame: str = "",
    elevation_deg: float = float("nan"),
) -> tuple[list[ObjectRecord], list[VotedInstance]]:
    """Records of one sample (batch of 1) from network outputs: runs the voting, keeps every
    voted instance as a detection (no predictor filter) and calls :func:`diagnose_points`.
    Returns the records and the voted instances."""
    from posenet.voting import VotingConfig, vote_poses

    cfg = voting or VotingConfig()
    dropped: list[DroppedInstance] = []
    voted = vote_poses(outputs, cloud_xyz, cfg, dropped=dropped)[0]
    cands = candidates_of(voted, [d for d in dropped if d.sample == 0])
    dets = [(v.class_id, v.sRT, v.scales) for v in voted]
    records = diagnose_points(gt, point_instance, point_classes(outputs)[0].cpu().numpy(), cands, dets,
                              cfg.min_points, frame=frame, elevation_deg=elevation_deg)
    return records, voted


DepthChoice = Literal["noisy", "clean"]


def frame_depth(frame: Frame, depth: DepthChoice = "noisy") -> np.ndarray:
    """The SimKinect depth of a frame (what the network trains and is evaluated on), or the
    rendered one with ``depth="clean"`` or when the frame has no noisy depth."""
    if depth == "noisy" and frame.depth_noisy is not None:
        return frame.depth_noisy
    if depth not in ("noisy", "clean"):
        raise ValueError(f"depth must be 'noisy' or 'clean', got {depth!r}")
    return frame.depth


def diagnose_frame(predictor: Any, frame: Frame, *, depth: DepthChoice = "noisy", seed: int | None = None,
                   name: str | None = None) -> list[ObjectRecord]:
    """One :class:`ObjectRecord` per GT object of ``frame`` through ``predictor``
    (a :class:`posenet.Predictor`), with the point sample :meth:`~posenet.Predictor.predict`
    would draw (``seed``, default the predictor's)."""
    d = frame_depth(frame, depth)
    prepared = predictor.prepare(frame.rgb, d, frame.intrinsics, seed=seed,
                                 label_maps=(np.asarray(frame.mask, dtype=np.int32),))
    point_instance = prepared.pop("label_maps")[0]
    dropped: list[DroppedInstance] = []
    outputs, voted = predictor.infer([prepared], dropped=dropped)
    voted = voted[0]
    dets = predictor.detections(d, frame.intrinsics, prepared, voted, dense=False)
    by_voted = {det.info["voted_index"]: i for i, det in enumerate(dets) if det.info.get("voted_index") is not None}
    detected = [by_voted.get(k, -1) for k in range(len(voted))]
    cands = candidates_of(voted, dropped, detected)
    elevation = camera_elevation_deg(frame.camera_pose)
    return diagnose_points(
        frame.instances, point_instance, point_classes(outputs)[0].cpu().numpy(), cands,
        [(det.class_id, det.sRT, det.scales) for det in dets], predictor.voting.min_points,
        frame=name if name is not None else frame.frame_id, elevation_deg=elevation,
    )


# --------------------------------------------------------------------------- summaries


def _median(values: Sequence[float] | np.ndarray) -> float | None:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else None


def _mean(values: Sequence[float] | np.ndarray) -> float | None:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(np.mean(v)) if v.size else None


def drop_reason_key(reason: str | None) -> str:
    """Short key of a voting drop reason (the text without its numbers)."""
    r = (reason or "").lower()
    for key, marker in (("class_too_few_points", "too few points of the class"),
                        ("instance_too_few_points", "fewer than min_points"),
                        ("degenerate_corners", "degenerate"), ("flat_box", "flat box")):
        if marker in r:
            return key
    return "non_finite" if "non-finite" in r else (r or "unknown")


def summarize(records: Sequence[ObjectRecord]) -> dict[str, Any]:
    """Figures of a group of records: counts per status, matched fraction, medians over the
    matched objects (extent ratios, width, tilt, |yaw|, translation, IoU) and breakdowns of
    the ``wrong_class`` predictions and ``dropped`` reasons."""
    counts = Counter(r.status for r in records)
    m = [r for r in records if r.matched]
    ratio = np.array([r.extent_ratio for r in m]).reshape(-1, 3)
    yaw = np.abs([r.yaw_deg for r in m])
    yaw = yaw[np.isfinite(yaw)]
    hv_mugs = [r for r in records if r.class_id == MUG_CLASS_ID and r.handle_visible]
    hv_yaw = np.abs([r.yaw_deg for r in hv_mugs if r.matched])
    out: dict[str, Any] = {
        "objects": len(records),
        "counts": {s: int(counts.get(s, 0)) for s in STATUSES},
        "matched_fraction": (len(m) / len(records)) if records else None,
        "shared_matches": sum(r.shared for r in m),
        "median_extent_ratio": {"x": _median(ratio[:, 0]), "y": _median(ratio[:, 1]), "z": _median(ratio[:, 2]),
                                "width_xz": _median([r.width_ratio for r in m])},
        "median_tilt_deg": _median([r.tilt_deg for r in m]),
        "median_abs_yaw_deg": _median(yaw),
        "yaw_within_20_fraction": float(np.mean(yaw <= YAW_OK_DEG)) if yaw.size else None,
        "median_trans_cm": _median([r.trans_cm for r in m]),
        "median_iou_exact": _median([r.iou_exact for r in m]),
        "median_iou_nocs": _median([r.iou_nocs for r in m]),
        "mean_iou_exact": _mean([r.iou_exact for r in m]),
        "mean_iou_nocs": _mean([r.iou_nocs for r in m]),
        "median_points": _median([r.n_points for r in records]),
        "wrong_class_as": dict(Counter(("background" if r.predicted_as == 0 else
                                        CATEGORY_NAMES.get(int(r.predicted_as), str(r.predicted_as)))
                                       for r in records if r.status == "wrong_class")),
        "drop_reasons": dict(Counter(drop_reason_key(r.drop_reason) for r in records if r.status == "dropped")),
    }
    if hv_mugs:
        hv_yaw = hv_yaw[np.isfinite(hv_yaw)]
        out["handle_visible_mugs"] = len(hv_mugs)
        out["handle_yaw_within_20_of_matched"] = float(np.mean(hv_yaw <= YAW_OK_DEG)) if hv_yaw.size else None
        out["handle_yaw_within_20_of_all"] = float(np.sum(hv_yaw <= YAW_OK_DEG) / len(hv_mugs))
    return out


def group_records(records: Sequence[ObjectRecord]) -> dict[str, dict[str, list[ObjectRecord]]]:
    """Records by class (category name), by camera-elevation band (top-down first) and, for
    mugs, by whether the handle is visible."""
    by_class: dict[str, list[ObjectRecord]] = {}
    for r in sorted(records, key=lambda r: r.class_id):
        by_class.setdefault(r.category, []).append(r)
    by_band: dict[str, list[ObjectRecord]] = {}
    for label in [b[0] for b in ELEVATION_BANDS] + ["unknown"]:
        sel = [r for r in records if r.band == label]
        if sel:
            by_band[label] = sel
    mugs = [r for r in records if r.class_id == MUG_CLASS_ID]
    by_handle = {k: v for k, v in (("handle visible", [r for r in mugs if r.handle_visible]),
                                   ("handle hidden", [r for r in mugs if not r.handle_visible])) if v}
    return {"class": by_class, "elevation": by_band, "mug_handle": by_handle}
