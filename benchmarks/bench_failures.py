"""Failure anatomy, measured: every ground-truth object of the test views, matched or why not.

    python -m benchmarks.bench_failures --bundle outputs/posenet/tiny/model.pt
    python -m benchmarks.bench_failures --bundle model.pt --views 0 --limit 30    # quick look

Runs an exported bundle (``python -m posenet export``) through
:func:`posenet.diagnostics.diagnose_frame` on the test frames (``--frames``, default
``cache/datasets/bench/test``: 30 scenes x 11 views, view 0 the top-down one; SimKinect
depth, as the network is trained and evaluated) and accounts for every ground-truth
object: matched to the detection of its class with the highest exact 3D IoU (as
``benchmarks.bench_views``), or missed for one reason -- ``few_points``, ``wrong_class``,
``unclustered``, ``merged``, ``dropped`` (with the voting's own drop reason),
``outscored`` or ``bad_box``, decided in that order from the network's outputs and the
voting's internals (:mod:`posenet.diagnostics` defines each). Matched objects get the
per-axis extent ratios, the up-axis tilt, the yaw about the up axis (non-symmetric
objects: mugs with a visible handle), the translation error and both IoUs.

Grouped per class, per camera-elevation band (the optical axis below the horizontal, world
z up: 90 = top-down) and, for mugs, by handle visibility. ``--views`` keeps some view
indices, ``--limit N`` N frames spread evenly over the selection.

Writes ``benchmarks/results/failures.md`` (the section) and
``benchmarks/results/failures.json`` (the per-group figures); ``--records PATH`` also writes
one JSON line per ground-truth object.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: spinning OpenMP threads on shared cores

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks.harness import cpu_model  # noqa: E402
from data.atomic import write_json_atomic, write_text_atomic  # noqa: E402
from posenet.diagnostics import (  # noqa: E402
    MATCHED,
    REASONS,
    STATUSES,
    ObjectRecord,
    diagnose_frame,
    group_records,
    summarize,
)

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
DEFAULT_BUNDLE = REPO / "outputs" / "posenet" / "tiny" / "model.pt"
DEFAULT_FRAMES = REPO / "cache" / "datasets" / "bench" / "test"

REASON_TEXT = {
    "few_points": "fewer than the voting's min_points sampled points lie on it",
    "wrong_class": "most of its sampled points are predicted as another class or background",
    "unclustered": "its class's points mostly left unassigned by the centre mean shift (votes scatter)",
    "merged": "its points went to a candidate that also holds a neighbour (majority of its points, or a centre "
              "nearer it)",
    "dropped": "its candidate was rejected by the voting (reason kept)",
    "outscored": "voted but not returned by the predictor (it has no score/cap/suppression step: never today)",
    "bad_box": "a detection of its class holds its points but no detection of its class overlaps it (IoU 0)",
}


def machine(threads: int) -> str:
    import torch

    return (f"{cpu_model()}, {os.cpu_count()} cores visible; Python {platform.python_version()}, torch "
            f"{torch.__version__}, numpy {np.__version__}; torch threads {threads}")


def _rel(p: Path) -> str:
    p = Path(p).resolve()
    return str(p.relative_to(REPO)) if p.is_relative_to(REPO) else str(p)


def pick(n: int, limit: int | None) -> list[int]:
    """Indices of ``limit`` frames spread evenly over ``n`` (all without a limit)."""
    if limit is None or limit >= n:
        return list(range(n))
    return sorted({int(i) for i in np.linspace(0, n - 1, max(limit, 1)).round()})


def diagnose_dataset(predictor: Any, dataset: Any, indices: Sequence[int], depth: str = "noisy",
                     progress: bool = False) -> list[ObjectRecord]:
    """Records of every GT object of ``dataset[i]`` for ``i`` in ``indices`` (a FrameDataset)."""
    records: list[ObjectRecord] = []
    t0 = time.perf_counter()
    for k, i in enumerate(indices):
        frame = dataset[i]
        records += diagnose_frame(predictor, frame, depth=depth, name=dataset.refs[i].name)  # type: ignore[arg-type]
        if progress and ((k + 1) % 25 == 0 or k + 1 == len(indices)):
            print(f"[failures] {k + 1}/{len(indices)} frames, {len(records)} objects, "
                  f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return records


def summary(records: Sequence[ObjectRecord], meta: dict[str, Any]) -> dict[str, Any]:
    """The JSON of the run: ``meta`` plus the figures of all objects and of every group."""
    groups = group_records(records)
    return {
        **meta,
        "statuses": list(STATUSES),
        "reasons": dict(REASON_TEXT),
        "all": summarize(records),
        "per_class": {k: summarize(v) for k, v in groups["class"].items()},
        "per_elevation": {k: {**summarize(v), "frames": len({r.frame for r in v})} for k, v in groups["elevation"].items()},
        "mug_handle": {k: summarize(v) for k, v in groups["mug_handle"].items()},
    }


def _f(v: float | None, fmt: str = ".2f") -> str:
    return "–" if v is None else format(v, fmt)


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.0f}%"


def _count_row(name: str, s: dict[str, Any], extra: str = "") -> str:
    c = s["counts"]
    return (f"| {name} |{extra} {s['objects']} | {c[MATCHED]} ({_pct(s['matched_fraction'])}) | "
            + " | ".join(str(c[r]) for r in REASONS) + f" | {_f(s['median_points'], '.0f')} |")


def _figure_row(name: str, s: dict[str, Any]) -> str:
    e = s["median_extent_ratio"]
    yaw_ok = s["yaw_within_20_fraction"]  # over the matched objects with a yaw (non-symmetric)
    return (f"| {name} | {s['counts'][MATCHED]} | {_f(e['x'])} | {_f(e['y'])} | {_f(e['z'])} | {_f(e['width_xz'])} | "
            f"{_f(s['median_tilt_deg'], '.1f')} | {_f(s['median_abs_yaw_deg'], '.1f')} | {_f(yaw_ok)} | "
            f"{_f(s['median_trans_cm'], '.1f')} | {_f(s['median_iou_exact'])} | {_f(s['median_iou_nocs'])} |")


def section(js: dict[str, Any]) -> str:
    """The Markdown section of a run's :func:`summary`."""
    reason_cols = " | ".join(REASONS)
    count_head = [f"| group | GT objects | matched | {reason_cols} | median points |",
                  "|---|---:|---:|" + "---:|" * (len(REASONS) + 1)]
    rows = [_count_row("all", js["all"])]
    rows += [_count_row(k, s) for k, s in js["per_class"].items()]
    rows += [_count_row(f"mug, {k}", s) for k, s in js["mug_handle"].items()]
    fig_head = ["| group | matched | x | y | z | width (x+z) | tilt (°) | \\|yaw\\| (°) | yaw ≤ 20° | trans (cm) "
                "| IoU exact | IoU NOCS |", "|---|---:|" + "---:|" * 10]
    figs = [_figure_row("all", js["all"])]
    figs += [_figure_row(k, s) for k, s in js["per_class"].items()]
    figs += [_figure_row(f"mug, {k}", s) for k, s in js["mug_handle"].items()]
    band_head = [f"| camera elevation (°) | frames | GT objects | matched | {reason_cols} | median points |",
                 "|---|---:|---:|---:|" + "---:|" * (len(REASONS) + 1)]
    bands = [_count_row(k, s, f" {s['frames']} |") for k, s in js["per_elevation"].items()]
    band_fig = [_figure_row(k, s) for k, s in js["per_elevation"].items()]
    details = []
    for k, s in js["per_class"].items():
        parts = []
        if s["wrong_class_as"]:
            parts.append("wrong class as " + ", ".join(f"{n} {c}" for c, n in sorted(s["wrong_class_as"].items(),
                                                                                    key=lambda x: -x[1])))
        if s["drop_reasons"]:
            parts.append("dropped: " + ", ".join(f"{n} {c}" for c, n in sorted(s["drop_reasons"].items(),
                                                                             key=lambda x: -x[1])))
        if s["counts"]["merged"]:
            parts.append(f"merged: {s['counts']['merged']}")
        if s["shared_matches"]:
            parts.append(f"matched to a detection shared with another object: {s['shared_matches']}")
        if parts:
            details.append(f"- {k}: " + "; ".join(parts))
    mug = js["per_class"].get("mug", {})
    views = "all views" if js["views"] is None else "views " + ",".join(map(str, js["views"]))
    if js["limit"] is not None:
        views += f", --limit {js['limit']}"
    lines = [
        f"## Failure anatomy of `{js['bundle']}`: every ground-truth object, matched or why not "
        f"(`{js.get('command', 'python -m benchmarks.bench_failures --bundle ' + js['bundle'])}`)",
        "",
        f"Machine: {js['machine']}. Bundle `{js['bundle']}`; frames `{js['frames_root']}` ({js['frames']} frames, "
        f"{views}; "
        f"{js['depth']} depth); {js['seconds']:.0f} s ({js['frames'] / max(js['seconds'], 1e-9):.2f} frames/s, "
        f"network, voting and diagnosis; load average before/after {js.get('load', '?')}: a shared machine). "
        f"Tabletop prior (`posenet/tabletop.py`): {'on' if js.get('tabletop') else 'off'}.",
        "",
        "Each ground-truth object is matched to the detection of its class with the highest exact 3D IoU (> 0), as "
        "in the views benchmark, or given the first reason that applies, from the network's outputs and the "
        f"voting's internals (`posenet/diagnostics.py`; the voting's min_points = {js['min_points']}):",
        "",
        *[f"- `{r}`: {REASON_TEXT[r]}" for r in REASONS],
        "",
        *count_head, *rows,
        "",
        "Matched objects, medians: extent ratio predicted / true along canonical x, y, z (x and z of symmetric "
        "objects only as the width), the up-axis tilt, |yaw| about the true up axis (non-symmetric objects only) "
        "and the fraction within 20°, the translation error and both IoUs:",
        "",
        *fig_head, *figs,
        "",
        "Per camera elevation (the optical axis below the horizontal; 90° = top-down):",
        "",
        *band_head, *bands,
        "",
        *fig_head, *band_fig,
    ]
    if details:
        lines += ["", "Breakdown of the missed objects:", "", *details]
    if mug:
        lines += ["", f"Mugs: {mug['objects']} objects, {mug.get('handle_visible_mugs', 0)} with the handle visible; "
                  f"of those, {_pct(mug.get('handle_yaw_within_20_of_all'))} are matched with the handle within 20° "
                  f"({_pct(mug.get('handle_yaw_within_20_of_matched'))} of the matched ones); median width "
                  f"(x + z) predicted / true {_f(mug['median_extent_ratio']['width_xz'])}."]
    lines += ["", f"Figures per group: `{js['json']}`.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from posenet.voting import TABLETOP_CHOICES

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", type=Path, default=DEFAULT_BUNDLE, help="exported bundle (or PoseModule .ckpt)")
    ap.add_argument("--frames", type=Path, default=DEFAULT_FRAMES, help="folder of test frames (NOCS layout + sidecars)")
    ap.add_argument("--views", default=None, help="comma-separated view indices to keep (default: all)")
    ap.add_argument("--limit", type=int, default=None, help="at most this many frames, spread evenly")
    ap.add_argument("--depth", choices=("noisy", "clean"), default="noisy", help="SimKinect (default) or rendered depth")
    ap.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, default=RESULTS / "failures.md", help="Markdown section to write")
    ap.add_argument("--json", type=Path, default=RESULTS / "failures.json", help="figures to write")
    ap.add_argument("--records", type=Path, default=None, help="also write one JSON line per GT object here")
    ap.add_argument("--tabletop", choices=TABLETOP_CHOICES, default="bundle",
                    help="the tabletop prior on the boxes (posenet.tabletop): as the bundle says, on (this version's "
                         "default settings) or off")
    args = ap.parse_args(argv)

    import torch

    from data.datasets import FrameDataset
    from posenet.predictor import Predictor
    from posenet.voting import with_tabletop

    torch.set_num_threads(args.threads)
    if not args.bundle.is_file():
        print(f"error: no bundle at {args.bundle} (python -m posenet export --ckpt CKPT --out {args.bundle})",
              file=sys.stderr)
        return 2
    views = None if args.views is None else sorted({int(v) for v in args.views.split(",") if v.strip()})
    try:
        dataset = FrameDataset(args.frames, views=None if views is None else set(views), load_coord=False)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    predictor = Predictor.from_checkpoint(args.bundle, device=args.device)
    predictor.voting = with_tabletop(predictor.voting, args.tabletop)
    indices = pick(len(dataset), args.limit)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    records = diagnose_dataset(predictor, dataset, indices, depth=args.depth, progress=True)
    seconds = time.perf_counter() - t0
    load = f"{load_before:.2f} / {os.getloadavg()[0]:.2f}"
    meta = {
        "command": "python -m benchmarks.bench_failures " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": machine(torch.get_num_threads()),
        "bundle": _rel(args.bundle),
        "frames_root": _rel(args.frames),
        "frames": len(indices),
        "views": views,
        "limit": args.limit,
        "depth": args.depth,
        "seconds": round(seconds, 1),
        "load": load,
        "min_points": predictor.voting.min_points,
        "tabletop": predictor.voting.tabletop is not None,
        "json": _rel(args.json),
    }
    js = summary(records, meta)
    text = section(js)
    write_json_atomic(args.json, js)
    write_text_atomic(args.out, text)
    if args.records is not None:
        write_text_atomic(args.records, "".join(json.dumps(r.to_json()) + "\n" for r in records))
    print(text)
    return 0

if __name__ == "__main__":
    sys.exit(main())
