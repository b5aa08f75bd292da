"""The demo's report: ``<out>/REPORT.md`` with the tables of every stage and pictures.

Pictures (under ``<out>/report/``): a test frame with predicted (red) and ground-truth
(green) boxes beside its noisy depth, the reconstruction's original-vs-twin renders
(written by ``python -m recon``) and the grasp attempts: each recorded joint trajectory
replayed in the original scene, seen by the shoulder camera before, at closing and after
the hold.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np

from data.atomic import write_text_atomic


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
    from posenet.overlay import draw_box_overlay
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
    from grasp.joint_commands import JointTrajectory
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


def stage_table(times: dict[str, float], reused: set[str] | frozenset[str] = frozenset()) -> list[str]:
    """Markdown rows of the stage times (s); stages finished by an earlier run say so, and
    the total is the sum over the stages, whichever run did them."""
    md = ["| stage | seconds |", "|---|---:|"]
    md += [f"| {k} | {v:.0f}{' (earlier run)' if k in reused else ''} |" for k, v in times.items()]
    md += [f"| **total** | **{sum(times.values()):.0f}** |"]
    return md


def _csv_rows(path: Path) -> dict[str, dict[str, float]]:
    """``{iou_mode: {metric: value}}`` from a ``posenet evaluate`` summary.csv."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    return {r.pop("iou_mode"): {k: float(v) for k, v in r.items()} for r in rows}


def _map_bullet(path: Path, title: str) -> str:
    if not path.is_file():
        return f"- Pose mAP, {title}: missing"
    rows = _csv_rows(path)
    parts = [f"{mode} IoU50 {r['iou50'] * 100:.1f} %, 10°5cm {r['10deg5cm'] * 100:.1f} %" for mode, r in rows.items()]
    return f"- Pose mAP, {title}: " + "; ".join(parts)


def shipped_vs_demo(out: Path) -> list[str]:
    """Markdown table: the demo's own short-trained network beside the shipped model, on the
    same test views, twins and grasps (empty when the shipped stage did not run)."""
    ship = out / "shipped"
    if not ship.is_dir():
        return []

    def cells(root: Path) -> list[str]:
        ev = root / "eval" / "pred" / "summary.csv"
        rows = _csv_rows(ev) if ev.is_file() else {}
        maps = [f"{rows[m][k] * 100:.1f}" if m in rows else "–" for m in ("exact", "nocs")
                for k in ("iou50", "10deg5cm")]
        rs = root / "recon" / "summary.json"
        cd = json.loads(rs.read_text())["summary"].get("scene_chamfer_mm_mean") if rs.is_file() else None
        gs = root / "grasp" / "summary.json"
        g = json.loads(gs.read_text()) if gs.is_file() else None
        return [*maps, _mm(cd), f"{g['n_success']} of {g['n_attempts']}" if g else "–"]

    md = ["| network | exact IoU50 | exact 10°5cm | NOCS IoU50 | NOCS 10°5cm | twin scene CD (mm) | grasps via the twin |",
          "|---|---:|---:|---:|---:|---:|---:|"]
    md.append("| the demo's own (minutes of training, this run) | " + " | ".join(cells(out)) + " |")
    md.append("| shipped (`models/`, trained on the 80 benchmark train scenes) | " + " | ".join(cells(ship)) + " |")
    return md


def at_a_glance(out: Path) -> list[str]:
    """Headline figures of the run, one bullet each ("missing" where a stage left nothing)."""
    md = []
    for kind, title in (("pred", "predicted segmentation"), ("gtseg", "GT segmentation")):
        md.append(_map_bullet(out / "eval" / kind / "summary.csv", title))
    rs = out / "recon" / "summary.json"
    if rs.is_file():
        summ = json.loads(rs.read_text())["summary"]
        cd = summ.get("scene_chamfer_mm_mean")
        md.append(
            f"- Twins: {summ['scenes']} scenes, scene Chamfer {cd:.1f} mm (mean), "
            f"{summ['unstable_scenes']} of {summ['simulated_scenes']} simulated twins unstable"
            if cd is not None
            else f"- Twins: {summ['scenes']} scenes (no ground truth to compare with)"
        )
    else:
        md.append("- Twins: missing")
    gs = out / "grasp" / "summary.json"
    if gs.is_file():
        g = json.loads(gs.read_text())
        md.append(f"- Grasps through the twin, judged in the original scene: {g['n_success']} of {g['n_attempts']}")
    else:
        md.append("- Grasps: missing")
    ship = out / "shipped"
    if ship.is_dir():  # the demo's optional shipped-model stage
        md.append(_map_bullet(ship / "eval" / "pred" / "summary.csv", "the shipped model, predicted segmentation"))
        gs = ship / "grasp" / "summary.json"
        if gs.is_file():
            g = json.loads(gs.read_text())
            md.append(f"- Grasps through the shipped model's twin: {g['n_success']} of {g['n_attempts']}")
    base = out / "baseline" / "grasp" / "summary.json"
    if base.is_file():  # the demo's optional comparison stage
        b = json.loads(base.read_text())
        md.append(
            f"- For comparison, the same grasps through the plane-based baseline twin (ground-truth "
            f"segmentation, no network): {b['n_success']} of {b['n_attempts']}"
        )
    return md


def embedded(markdown: str, levels: int = 2) -> str:
    """``markdown`` with its headings moved ``levels`` down, to sit inside a report section."""
    return "\n".join("#" * levels + line if line.startswith("#") else line for line in markdown.splitlines())


def _mm(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f}"


def recon_tables(summary: dict) -> list[str]:
    """Markdown of a ``python -m recon`` summary.json: the totals, a row per scene and a row
    per original object (the twin object matched to it and their Chamfer distance, mm)."""
    s = summary["summary"]
    md = [
        f"{s['scenes']} scenes; scene Chamfer mean {_mm(s.get('scene_chamfer_mm_mean'))} mm, "
        f"median {_mm(s.get('scene_chamfer_mm_median'))} mm ({s.get('chamfer', 'mm')}); "
        f"unstable twins {s['unstable_scenes']} of {s['simulated_scenes']} simulated; "
        f"empty twins {s['empty_twins']}; failed scenes {s['failed_scenes']}.",
        "",
        "| scene | objects (original) | objects (twin) | scene CD mm | unstable | seconds |",
        "|---|---:|---:|---:|---|---:|",
    ]
    for sc in summary["scenes"]:
        md.append(
            f"| {sc['scene_id']} | {sc.get('objects_original', '–')} | {sc.get('objects', '–')} "
            f"| {_mm(sc.get('scene_chamfer_mm'))} | {'yes' if sc.get('unstable') else 'no'} "
            f"| {sc.get('seconds', 0.0):.1f} |"
        )
    md += ["", "| scene | object | category | model | twin model | twin category | CD mm |",
           "|---|---:|---|---|---|---|---:|"]
    for sc in summary["scenes"]:
        for o in sc.get("per_object", []):
            md.append(
                f"| {sc['scene_id']} | {o['instance_id']} | {o['category']} | {o['model_id']} "
                f"| {o.get('twin_model_id') or '(none)'} | {o.get('twin_category') or '–'} | {_mm(o.get('chamfer_mm'))} |"
            )
    return md


def write_report(
    out: Path, bundle: Path, dataset: Path, times: dict[str, float], reused: set[str] | frozenset[str] = frozenset()
) -> Path:
    """Assemble ``<out>/REPORT.md``; missing pieces are reported as missing, not hidden."""
    pics = out / "report"
    pics.mkdir(parents=True, exist_ok=True)
    md = ["# Demo report", "", "The whole chain on the embedded procedural default (`make demo`).", ""]
    md += ["## At a glance", "", *at_a_glance(out), "",
           "The demo's own network comes from a few minutes of training on a few hundred frames: it "
           "shows that every stage runs and feeds the next. The shipped model (`models/`, trained two hours "
           "on the benchmark scenes, with the tabletop prior on its boxes; none of the demo's objects or "
           "scenes among them, see its model card) shows what the pipeline does with a better network. `benchmarks/BENCHMARKS.md` has the measured figures.", ""]
    versus = shipped_vs_demo(out)
    if versus:
        md += ["Both networks on the same test views, twins from the top-down view, the same grasps:", "",
               *versus, ""]
    md += ["## Stage times", "", *stage_table(times, reused)]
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
        md += [embedded(summary.read_text()), ""] if summary.exists() else ["(missing)", ""]
    md += ["## Reconstruction (top-down view, FFB6D-8OBB detections + CAD matching)", ""]
    rs = out / "recon" / "summary.json"
    md += [*recon_tables(json.loads(rs.read_text())), ""] if rs.exists() else ["(missing)", ""]
    for png in sorted((out / "recon").glob("*.png")):
        md += [f"![original (left) and twin (right)]({_rel(png, out)})", ""]
    md += ["## Grasps with the reconstructed twin and trajectory transfer", ""]
    gs = out / "grasp" / "summary.md"
    md += [embedded(gs.read_text()), ""] if gs.exists() else ["(missing)", ""]
    try:
        shots = grasp_pictures(out, pics)
        if shots:
            md += ["Each attempt's joint trajectory (planned in the twin) replayed in the original scene, "
                   "shoulder camera: before, at closing, after the hold.", ""]
        md += [f"![{caption}]({_rel(p, out)})\n" for p, caption in shots]
    except Exception as e:  # the report must still be written
        md += [f"(grasp pictures failed: {e})", ""]
    baseline = out / "baseline" / "grasp" / "summary.md"
    if baseline.exists():
        md += [
            "## For comparison: grasps through the plane-based baseline twin",
            "",
            "The thesis's baseline (3.2.1): twins fitted to planes of the ground-truth segmentation, no "
            "network. Same scenes, grasp config and trajectory transfer as above.",
            "",
            embedded(baseline.read_text()),
            "",
        ]
    ship = out / "shipped"
    if ship.is_dir():
        md += ["## The shipped model on the same test views", ""]
        summary = ship / "eval" / "pred" / "summary.md"
        md += [embedded(summary.read_text()), ""] if summary.exists() else ["(mAP missing)", ""]
        rs = ship / "recon" / "summary.json"
        md += ["### Its twins (top-down view)", ""]
        md += [*recon_tables(json.loads(rs.read_text())), ""] if rs.exists() else ["(missing)", ""]
        for png in sorted((ship / "recon").glob("*.png")):
            md += [f"![original (left) and twin (right), shipped model]({_rel(png, out)})", ""]
        gs = ship / "grasp" / "summary.md"
        md += ["### Grasps through its twins", ""]
        md += [embedded(gs.read_text()), ""] if gs.exists() else ["(missing)", ""]
    path = out / "REPORT.md"
    write_text_atomic(path, "\n".join(md))
    return path
