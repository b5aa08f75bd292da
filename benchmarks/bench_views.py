"""Thesis Figure 3.11: pose accuracy from the top-down view only vs from all views.

    python -m benchmarks.bench_views [--results outputs/posenet/tiny/test_results/pred]

Reads the per-frame result JSONs that ``python -m posenet predict`` writes (by default
those of ``benchmarks.train_tiny``: the tiny model on the 30 held-out test scenes of
``cache/datasets/bench``, 11 views each, view 0 the top-down one). Frame files are named
``<scene>__<view>.json``.

Figure 3.11 reports, per view set, the fraction of ground-truth objects whose matched
prediction is within 5 deg 1 cm and 5 deg 5 cm, and the means over matched objects of the
exact ("pyt3d") and NOCS-compatible 3D IoU, the scale error, the rotation error (deg) and
the translation error (cm). We match each ground-truth object to the same-class prediction
of highest exact IoU in its frame (unmatched objects count as failures in the accuracies and
are left out of the means; their number is reported). The NOCS-protocol mAP of each view
set is given beside it.

Writes ``benchmarks/results/views.md``.
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

import numpy as np

from benchmarks.harness import write_section
from data.conventions import CATEGORY_NAMES, MUG_CLASS_ID
from posenet.frame_errors import matched_errors
from posenet.metrics import (
    compute_pose_map_modes,
    read_results_json,
    reported_values,
)

REPO = Path(__file__).resolve().parents[1]
DEFAULT_RESULTS = REPO / "outputs" / "posenet" / "tiny" / "test_results" / "pred"
RESULT = REPO / "benchmarks" / "results" / "views.md"
TOP_DOWN_VIEW = 0
EVAL_CLASS_IDS = (1, 2, 4, 6)  # bottle, bowl, can, mug: the tabletop categories
# Figure 3.11 (FFB6D-8OBB on the thesis's SAPIEN test scenes): all views, top-down only.
# The figure is a chart whose extracted text interleaves the two rows; this pairing is the
# one under which every top-down value is the better one, as the thesis's text says.
THESIS = {
    "all views": (0.521073, 0.754789, 0.645740, 0.456587, 0.015299, 17.480230, 1.172080),
    "top-down": (0.629504, 0.794331, 0.845374, 0.606689, 0.013197, 13.331079, 0.905782),
}
COLUMNS = ("5°1cm", "5°5cm", "mIoU exact", "mIoU NOCS", "scale err", "rot err (°)", "trans err (cm)")


def view_of(path: Path) -> int:
    """View index from a ``<scene>__<view>.json`` file name."""
    try:
        return int(path.stem.rsplit("__", 1)[1])
    except (IndexError, ValueError) as err:
        raise ValueError(f"{path}: expected a frame file named <scene>__<view>.json") from err


def per_class_lines(e: dict[str, np.ndarray]) -> list[str]:
    """Markdown rows per class: matched objects, the median predicted / true width (x and z
    extents), and for mugs with a visible handle the median |yaw error| (the handle's
    direction about the up axis) and the fraction within 10 degrees."""
    lines = ["| class | GT objects | matched | width pred / true (median) | handle yaw err (°, median) "
             "| handle within 10° |", "|---|---:|---:|---:|---:|---:|"]
    for cid in sorted({int(c) for c in e["class_id"]}):
        sel = e["class_id"] == cid
        matched = sel & ~np.isnan(e["rot"])
        yaw = "–", "–"
        if cid == MUG_CLASS_ID:
            handle = np.abs(e["yaw_err"][matched & (e["handle_visible"] > 0)])
            if handle.size:
                yaw = f"{np.median(handle):.1f}", f"{np.mean(handle < 10):.2f}"
        width = f"{np.median(e['width_ratio'][matched]):.2f}" if matched.any() else "–"
        lines.append(f"| {CATEGORY_NAMES[cid]} | {int(sel.sum())} | {int(matched.sum())} | {width} | {yaw[0]} | {yaw[1]} |")
    return lines


def up_axis_row(e: dict[str, np.ndarray]) -> tuple[float, float, float]:
    """Medians over the matched objects (degrees): the camera's elevation above the table
    (90 = looking straight down), the angle between the predicted and true up axes (object
    canonical y), and how far the prediction leans toward the top of the image (camera -y)
    more than the truth does."""
    return (float(np.nanmedian(e["elevation"])), float(np.nanmedian(e["up_err"])), float(np.nanmedian(e["up_tilt"])))


def figure_row(e: dict[str, np.ndarray]) -> tuple[float, ...]:
    ok = ~np.isnan(e["rot"])
    rot, trans = np.where(ok, e["rot"], np.inf), np.where(ok, e["trans"], np.inf)
    return (float(np.mean((rot < 5) & (trans < 1))), float(np.mean((rot < 5) & (trans < 5))),
            float(np.nanmean(e["iou_exact"])), float(np.nanmean(e["iou_nocs"])), float(np.nanmean(e["scale"])),
            float(np.nanmean(e["rot"])), float(np.nanmean(e["trans"])))


def run(results: Path) -> str:
    files = sorted(results.glob("*.json"))
    if not files:
        raise FileNotFoundError(f"no result JSONs in {results}: run `python -m benchmarks.train_tiny` first")
    by_file = {p: read_results_json(p) for p in files}  # each file read once
    sets = {"all views": files, "top-down": [p for p in files if view_of(p) == TOP_DOWN_VIEW]}
    lines = [
        "## Top-down view vs all views (thesis Figure 3.11; `python -m benchmarks.bench_views`)",
        "",
        f"Machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}. "
        f"Results: `{results.relative_to(REPO) if results.is_relative_to(REPO) else results}` "
        f"({len(files)} frames; top-down = view {TOP_DOWN_VIEW}).",
        "",
        "Each ground-truth object is matched to the same-class prediction of highest exact IoU in its "
        "frame; 5°1cm / 5°5cm are fractions of all ground-truth objects (an unmatched one fails), the "
        "other columns means over the matched ones. Rotation error about the symmetry axis is ignored "
        "for symmetric objects, as in NOCS.",
        "",
        "| views | frames | GT objects | unmatched | " + " | ".join(COLUMNS) + " |",
        "|---|---:|---:|---:|" + "---:|" * len(COLUMNS),
    ]
    maps, errors = {}, {}
    for name, paths in sets.items():
        frames = [f for p in paths for f in by_file[p]]
        e = errors[name] = matched_errors(frames)
        row = figure_row(e)
        n_gt = int(e["rot"].size)
        lines.append(f"| {name} (ours) | {len(paths)} | {n_gt} | {int(np.isnan(e['rot']).sum())} | "
                     + " | ".join(f"{v:.3f}" for v in row) + " |")
        maps[name] = compute_pose_map_modes(frames, iou_modes=("exact", "nocs"), class_ids=EVAL_CLASS_IDS)
    for name, row in THESIS.items():
        lines.append(f"| {name} (thesis) | | | | " + " | ".join(f"{v:.3f}" for v in row) + " |")
    lines += [
        "",
        "NOCS-protocol mAP (%) of the same frames:",
        "",
        "| views | IoU mode | IoU25 | IoU50 | IoU75 | 5°2cm | 5°5cm | 10°2cm | 10°5cm | 10°10cm |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    keys = ("iou25", "iou50", "iou75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "10deg10cm")
    for name, by_mode in maps.items():
        for mode, res in by_mode.items():
            vals = reported_values(res)
            lines.append(f"| {name} | {mode} | " + " | ".join(f"{100 * float(vals[k]):.1f}" for k in keys) + " |")
    lines += [
        "",
        "Per class, exact IoU (mAP %, IoU25 / IoU50 / IoU75 / 5°5cm / 10°5cm), and the mugs whose handle shows (a mug whose "
        "handle is hidden is symmetric: any yaw passes the 5° tests):",
        "",
        "| views | " + " | ".join(CATEGORY_NAMES[c] for c in EVAL_CLASS_IDS) + " | mugs, handle visible |",
        "|---|" + "---:|" * (len(EVAL_CLASS_IDS) + 1),
    ]
    for name, paths in sets.items():
        exact = maps[name]["exact"]
        cells = [" / ".join(f"{100 * v:.1f}" for v in (*(exact.iou_ap_at(t, c) for t in (0.25, 0.5, 0.75)),
                                                         exact.pose_ap_at(5, 5, c), exact.pose_ap_at(10, 5, c)))
                 for c in EVAL_CLASS_IDS]
        handles = np.concatenate([np.asarray(f.gt_handle_visibility, dtype=bool)[np.asarray(f.gt_class_ids) == MUG_CLASS_ID]
                                  for p in paths for f in by_file[p]])
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {int(handles.sum())} of {handles.size} |")
    lines += [
        "",
        "Per view (predicted segmentation; views are ordered ring by ring, view 0 the top-down one):",
        "",
        "| view | frames | " + " | ".join(COLUMNS) + " | elevation (°) | up-axis err (°) | up leans to image top (°) |",
        "|---:|---:|" + "---:|" * (len(COLUMNS) + 3),
    ]
    for v in sorted({view_of(p) for p in files}):
        paths = [p for p in files if view_of(p) == v]
        e = matched_errors([f for p in paths for f in by_file[p]])
        lines.append(f"| {v} | {len(paths)} | " + " | ".join(f"{x:.3f}" for x in figure_row(e)) + " | "
                     + " | ".join(f"{x:.1f}" for x in up_axis_row(e)) + " |")
    lines += [
        "",
        "The last three columns are medians over the matched objects: the camera's elevation above the "
        "table (90° = straight down), the angle between the predicted and the true up axis (canonical y; "
        "defined for every class), and how much more the predicted up axis leans toward the top of the "
        "image than the true one. The predicted up axis is pulled toward the one of the middle of the "
        "elevation range (where the lean is about 0): it leans toward the image top in the high views and "
        "away from it in the low ones, and near the top-down view that lean is the whole error. That is "
        "what a network regressing toward its average training view does, and what the reconstruction's "
        "physical refinement undoes by setting objects upright on the table.",
    ]
    lines += [
        "",
        "Per class, all views: how wide the predicted boxes are against the true ones, and whether a mug's "
        "handle direction is found (the yaw about the up axis, which the 5° tests need for a mug whose handle "
        "shows):",
        "",
        *per_class_lines(errors["all views"]),
    ]
    lines += [
        "",
        "Setup differences: the thesis's network is the full FFB6D-8OBB trained on its SAPIEN dataset "
        f"(ShapeNet models); ours is the network whose results are `{_short(results)}` (its training is in its own "
        "section), trained on a CPU on procedural models (31 of the 1201 views per training scene, so 80 top-down "
        "frames of 2480, drawn more often in training), so absolute values are far apart.",
        "",
    ]
    return "\n".join(lines)


def _short(path: Path) -> str:
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, default=DEFAULT_RESULTS, help="folder of per-frame result JSONs")
    parser.add_argument("--out", type=Path, default=RESULT, help="Markdown section to write")
    args = parser.parse_args(argv)
    text = run(args.results.resolve())
    write_section(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
