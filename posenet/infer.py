"""Run an exported bundle (or a shipped model's name) over dataset frames and write one
result JSON per frame (predicted segmentation) for ``python -m posenet evaluate``::

    python -m posenet infer --model ffb6d_8obb_tabletop --frames outputs/demo/dataset/test --out DIR
    python -m posenet evaluate DIR --iou exact,nocs --out EVAL

This is what ``python -m posenet predict`` writes under ``pred/``, from a bundle instead of a
Lightning checkpoint (bundles carry no optimiser state and no training config). Frames whose
JSON exists are skipped, so an interrupted run resumes. Frame ``i`` is sampled with seed
``i``; the run is reproducible.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from posenet.metrics import FrameResult, write_frame_json
from posenet.voting import TABLETOP_CHOICES


def frame_result(frame, detections, image_id: str) -> FrameResult:
    """A :class:`FrameResult` of a :class:`~data.nocs_format.Frame`'s ground truth and the
    ``Detection``s predicted on it."""
    gt = frame.instances
    return FrameResult(
        gt_class_ids=np.array([g.class_id for g in gt], dtype=np.int64),
        gt_RTs=np.array([g.sRT for g in gt], dtype=np.float64).reshape(-1, 4, 4),
        gt_scales=np.array([g.scales for g in gt], dtype=np.float64).reshape(-1, 3),
        gt_handle_visibility=np.array([int(g.handle_visible) for g in gt], dtype=np.int64),
        pred_class_ids=np.array([d.class_id for d in detections], dtype=np.int64),
        pred_scores=np.array([d.score for d in detections], dtype=np.float64),
        pred_RTs=np.array([d.sRT for d in detections], dtype=np.float64).reshape(-1, 4, 4),
        pred_scales=np.array([d.scales for d in detections], dtype=np.float64).reshape(-1, 3),
        image_id=image_id,
        source=f"frame {image_id}",
    )


def parse_views(text: str | None) -> set[int] | None:
    """``top-down`` -> {0}; ``0,10,20`` -> that set; None/``all`` -> every view."""
    if text is None or text == "all":
        return None
    if text == "top-down":
        return {0}
    try:
        return {int(v) for v in text.split(",") if v.strip()}
    except ValueError:
        raise ValueError(f"--views: expected 'all', 'top-down' or comma-separated view indices, got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, help="bundle path (python -m posenet export) or shipped model name")
    parser.add_argument("--frames", required=True, type=Path, help="dataset folder (any layout of data.datasets)")
    parser.add_argument("--out", required=True, type=Path, help="folder for the per-frame result JSON")
    parser.add_argument("--views", default=None, help="'all' (default), 'top-down' or view indices 0,10,...")
    parser.add_argument("--depth", choices=("noisy", "clean"), default="noisy",
                        help="which stored depth the network sees (default: the SimKinect one, as in training)")
    parser.add_argument("--limit", type=int, default=None, help="first N frames only")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--tabletop", choices=TABLETOP_CHOICES, default="bundle",
                        help="the tabletop prior on the boxes (posenet.tabletop): as the bundle says (default), on (this version's default settings) or off")


def run(args: argparse.Namespace) -> int:
    import torch
    from tqdm import tqdm

    from data.datasets import FrameDataset
    from posenet.predictor import Predictor
    from posenet.voting import with_tabletop

    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        predictor = Predictor.from_checkpoint(args.model)
        predictor.voting = with_tabletop(predictor.voting, args.tabletop)
        frames = FrameDataset(args.frames, views=parse_views(args.views), load_coord=False)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    n = len(frames) if args.limit is None else min(args.limit, len(frames))
    args.out.mkdir(parents=True, exist_ok=True)
    written = 0
    for i in tqdm(range(n), desc="infer", unit="frame"):
        image_id = frames.refs[i].name
        path = args.out / (image_id.replace("/", "_") + ".json")
        if path.exists():
            continue
        frame = frames[i]
        depth = frame.depth
        if args.depth == "noisy":
            if frame.depth_noisy is None:
                print(f"error: {image_id}: --depth noisy but the frame has no _depth_noisy.png", file=sys.stderr)
                return 2
            depth = frame.depth_noisy
        detections = predictor.predict(frame.rgb, depth, frame.intrinsics, seed=i, dense=False)
        write_frame_json(path, frame_result(frame, detections, image_id))
        written += 1
    print(f"{written} frames written, {n - written} already there: {args.out}")
    return 0
