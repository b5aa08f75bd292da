"""``python -m posenet evaluate``: NOCS-protocol pose mAP tables from result files.

Reads per-image results (JSON written by this project, or NOCS pickles with
``--trust-pickle``), evaluates them for each requested 3D IoU mode and writes into ``--out``:

* ``summary.md`` / ``summary.csv``: one row per IoU mode with IoU25, IoU50, IoU75, 5°2cm,
  5°5cm, 10°2cm, 10°5cm, 10°10cm (mean over classes), in the shape of the thesis's Table 3.2,
  followed (Markdown) by the per-class tables;
* ``per_class_<mode>.md`` / ``.csv``: the same metrics per class, with object counts;
* ``ap_curves_<mode>.json``: the full AP curves over the threshold grids;
* ``plots/<mode>_{iou,degree,shift}_ap.png``: AP against each threshold, per class and mean.

Example::

    python -m posenet evaluate outputs/val_results/ --iou exact,nocs --out outputs/eval
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from data.atomic import write_json_atomic, write_text_atomic
from data.conventions import CATEGORY_IDS
from posenet.metrics.iou3d import IOU_MODES
from posenet.metrics.plots import plot_ap_curves
from posenet.metrics.protocol import (
    IOU_POSE_THRESHOLD,
    NoGroundTruthError,
    PoseMAPResult,
    compute_pose_map_modes,
)
from posenet.metrics.results_io import load_results
from posenet.metrics.tables import class_label, per_class_rows, summary_rows, to_csv, to_markdown


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the ``evaluate`` arguments on ``parser``."""
    parser.add_argument("results", nargs="+", type=Path, help="result JSON files or folders of them (or pickles)")
    parser.add_argument(
        "--iou",
        default="exact,nocs",
        type=_iou_modes,
        help=f"comma-separated IoU modes out of {','.join(IOU_MODES)} (default: exact,nocs)",
    )
    parser.add_argument("--out", required=True, type=Path, help="output folder for tables and plots")
    parser.add_argument(
        "--trust-pickle",
        action="store_true",
        help="allow reading NOCS .pkl result files (unpickling runs code from the file)",
    )
    parser.add_argument(
        "--classes",
        default=None,
        type=_class_ids,
        help="comma-separated class names or ids to evaluate (default: those in the ground truth)",
    )
    parser.add_argument(
        "--use-matches-for-pose",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="restrict pose matching to IoU matches at --iou-pose-threshold, as NOCS does (default: on)",
    )
    parser.add_argument("--iou-pose-threshold", type=float, default=IOU_POSE_THRESHOLD, help="default: 0.1")


def run(args: argparse.Namespace) -> int:
    """Evaluate and write the outputs; returns the process exit code (2 on any error).

    Results with nothing to evaluate are an error, not a table of "-": a folder without
    result files, result files without frames, and frames without a ground-truth object of
    the evaluated classes each exit 2 with a message that names the results given.
    """
    where = ", ".join(str(p) for p in args.results)
    try:
        frames = load_results(args.results, trust_pickle=args.trust_pickle)
        if not frames:
            raise NoGroundTruthError("the result files hold no frames")
        results = compute_pose_map_modes(
            frames,
            iou_modes=args.iou,
            class_ids=args.classes,
            use_matches_for_pose=args.use_matches_for_pose,
            iou_pose_threshold=args.iou_pose_threshold,
        )
    except NoGroundTruthError as err:
        print(f"error: nothing to evaluate in {where}: {err}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError, PermissionError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    write_report(results, args.out, sources=[str(p) for p in args.results])
    print(to_markdown(summary_rows(results), "iou_mode"), end="")
    print(f"wrote {args.out}/summary.md, summary.csv, per-class tables and plots")
    return 0


def write_report(results: dict[str, PoseMAPResult], out: Path, sources: list[str] | None = None) -> None:
    """Write the tables, curves and plots of ``results`` (``{mode: result}``) into ``out``."""
    out = Path(out)
    first = next(iter(results.values()))
    rows = summary_rows(results)
    classes = ", ".join(f"{class_label(c)} ({n} GT)" for c, n in zip(first.class_ids, first.num_gt, strict=True))
    pose_rule = (
        f"pose matched among IoU-{first.iou_pose_threshold:g} matches (NOCS protocol)"
        if first.use_matches_for_pose
        else "pose matched among all detections"
    )
    md = [
        "# Pose evaluation",
        "",
        f"{first.num_frames} frames; classes: {classes}; {pose_rule}.",
        "mAP (%) is the mean over classes with ground truth. IoU modes: `exact` = true oriented-box IoU; "
        "`nocs` = NOCS's compute_3d_iou_new, axis bug included (comparable with published tables); "
        "`aabb` = camera-frame axis-aligned hulls.",
    ]
    if sources:
        md += ["", "Results: " + ", ".join(f"`{s}`" for s in sources)]
    md += ["", to_markdown(rows, "iou_mode")]
    write_text_atomic(out / "summary.csv", to_csv(rows, "iou_mode"))
    for mode, res in results.items():
        class_rows = per_class_rows(res)
        table = to_markdown(class_rows, "class")
        md += [f"## Per class, {mode} IoU", "", table]
        write_text_atomic(out / f"per_class_{mode}.md", f"# Per class, {mode} IoU\n\n{table}")
        write_text_atomic(out / f"per_class_{mode}.csv", to_csv(class_rows, "class"))
        write_json_atomic(out / f"ap_curves_{mode}.json", res.to_dict(), indent=None)
        plot_ap_curves(res, out / "plots", prefix=f"{mode}_")
    write_text_atomic(out / "summary.md", "\n".join(md))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m posenet evaluate", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_arguments(parser)
    return run(parser.parse_args(argv))


def _iou_modes(text: str) -> tuple[str, ...]:
    modes = tuple(m.strip() for m in text.split(",") if m.strip())
    bad = [m for m in modes if m not in IOU_MODES]
    if not modes or bad:
        raise argparse.ArgumentTypeError(f"IoU modes must be a comma-separated subset of {IOU_MODES}, got {text!r}")
    return modes


def _class_ids(text: str) -> tuple[int, ...]:
    ids = []
    for item in (t.strip() for t in text.split(",")):
        if not item:
            continue
        if item.isdigit() and int(item) >= 1:
            ids.append(int(item))
        elif item in CATEGORY_IDS:
            ids.append(CATEGORY_IDS[item])
        else:
            raise argparse.ArgumentTypeError(
                f"unknown class {item!r}; use ids >= 1 or names out of {sorted(CATEGORY_IDS)}"
            )
    if not ids:
        raise argparse.ArgumentTypeError("--classes needs at least one class")
    return tuple(ids)


if __name__ == "__main__":
    sys.exit(main())
