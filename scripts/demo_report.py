"""The demo's report: ``<out>/REPORT.md`` with the tables of every stage and pictures.

Pictures (under ``<out>/report/``): a test frame with predicted (red) and ground-truth
(green) boxes beside its noisy depth, the reconstruction's original-vs-twin renders
(written by ``python -m recon``) and the grasp attempts: each recorded joint trajectory
replayed in the original scene, seen by the shoulder camera before, at closing and after
the hold.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np


def _rel(p: Path, out: Path) -> str:
    return str(p.relative_to(out))


def depth_colour(depth: np.ndarray) -> np.ndarray:
    """uint8 RGB turbo colouring of a depth image (black = invalid)."""
    valid = depth > 0
    if not valid.any():
        return np.zeros((*depth.shape, 3), np.uint8)
    lo, hi = np.percentile(depth[valid], [1, 99])
    norm = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
    img = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1].copy()
    img[~valid] = 0
    return img


def frame_picture(bundle: Path, dataset: Path, dest: Path) -> Path | None:
    """Predicted vs GT boxes on the first test frame, next to its noisy depth."""
    from data.datasets import FrameDataset
    from posenet.module import draw_box_overlay
    from posenet.predictor import Predictor

    frames = FrameDataset(dataset / "test")
    frame = frames[0]
    depth = frame.depth_noisy if frame.depth_noisy is not None else frame.depth
    dets = Predictor.from_checkpoint(bundle).predict(frame.rgb, depth, frame.intrinsics)
    overlay = draw_box_overlay(frame.rgb, frame.intrinsics, [(i.sRT, i.scales) for i in frame.instances],
                               [(d.sRT, d.scales) for d in dets])
    img = np.concatenate([overlay, depth_colour(depth)], axis=1)
    dest.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(dest), img[..., ::-1])
    return dest


def grasp_pictures(out: Path, dest_dir: Path, limit: int = 8) -> list[tuple[Path, str]]:
    """Pictures of up to ``limit`` grasp attempts of ``<out>/grasp`` that left a trajectory
    (the benchmark's ``--save-trajectories``); existing pictures are reused."""
    from data.scene_spec import SceneSpec
    from grasp.benchmark import DatabaseResolver, find_scenes, read_attempts
    from grasp.executor import JointTrajectory
    from grasp.pictures import outcome_picture

    grasp_dir = out / "grasp"
    attempts = read_attempts(grasp_dir / "attempts.jsonl") if (grasp_dir / "attempts.jsonl").is_file() else []
    specs = {SceneSpec.load(p).scene_id: p for p in find_scenes(out / "grasp_scenes")} \
        if (out / "grasp_scenes").is_dir() else {}
    resolve = DatabaseResolver()
    made = []
    for row in attempts:
        o = row["outcome"]
        traj = grasp_dir / "trajectories" / f"{o['scene_id']}_{o['target_id']}.json"
        if not traj.is_file() or o["scene_id"] not in specs:
            continue
        verdict = "success" if o["success"] else f"failed: {o['reason']}"
        caption = f"{o['scene_id']} object {o['target_id']} ({o['category']}): {verdict}"
        dest = dest_dir / f"grasp_{o['scene_id']}_{o['target_id']}.png"
        if not dest.is_file():
            commands = JointTrajectory.load(traj)
            if len(commands) == 0:  # nothing was executed (e.g. no twin of the target): nothing to show
                continue
            spec = SceneSpec.load(specs[o["scene_id"]])
            outcome_picture(spec, resolve(spec), commands, dest, caption)
        made.append((dest, caption))
        if len(made) == limit:
            break
    return made


def write_report(out: Path, bundle: Path, dataset: Path, times: dict[str, float]) -> Path:
    """Assemble ``<out>/REPORT.md``; missing pieces are reported as missing, not hidden."""
    pics = out / "report"
    pics.mkdir(parents=True, exist_ok=True)
    md = ["# Demo report", "", "The whole chain on the embedded procedural default (`make demo`).", ""]
    md += ["## Stage times", "", "| stage | seconds |", "|---|---:|"]
    md += [f"| {k} | {v:.0f} |" for k, v in times.items()]
    n_frames = {s: len(list((dataset / s).rglob("*_meta.json"))) for s in ("train", "test")}
    md += ["", "## Dataset", "", f"- frames: {n_frames['train']} train, {n_frames['test']} test "
           f"(`{_rel(dataset, out)}`, NOCS layout with SimKinect depth)", ""]
    try:
        pic = frame_picture(bundle, dataset, pics / "frame_boxes.png")
        md += [f"![predicted (red) and ground-truth (green) boxes, noisy depth]({_rel(pic, out)})", ""]
    except Exception as e:  # the report must still be written
        md += [f"(frame picture failed: {e})", ""]
    for kind, title in (("pred", "predicted segmentation"), ("gtseg", "ground-truth segmentation (GTseg)")):
        summary = out / "eval" / kind / "summary.md"
        md += [f"## Pose mAP, {title}", ""]
        md += [summary.read_text(), ""] if summary.exists() else ["(missing)", ""]
    md += ["## Reconstruction (top-down view, FFB6D-8OBB detections + CAD matching)", ""]
    rs = out / "recon" / "summary.json"
    if rs.exists():
        md += ["```json", json.dumps(json.loads(rs.read_text()), indent=1)[:4000], "```", ""]
    for png in sorted((out / "recon").glob("*.png")):
        md += [f"![original (left) and twin (right)]({_rel(png, out)})", ""]
    md += ["## Grasps with the reconstructed twin and trajectory transfer", ""]
    gs = out / "grasp" / "summary.md"
    md += [gs.read_text(), ""] if gs.exists() else ["(missing)", ""]
    try:
        shots = grasp_pictures(out, pics)
        if shots:
            md += ["Each attempt's joint trajectory (planned in the twin) replayed in the original scene, "
                   "shoulder camera: before, at closing, after the hold.", ""]
        md += [f"![{caption}]({_rel(p, out)})\n" for p, caption in shots]
    except Exception as e:  # the report must still be written
        md += [f"(grasp pictures failed: {e})", ""]
    path = out / "REPORT.md"
    path.write_text("\n".join(md))
    return path
