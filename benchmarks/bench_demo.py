"""`make demo` from a fresh clone: its wall time, stage by stage, and what it reports.

Run ``python -m benchmarks.bench_demo`` (about 20 minutes on a 2-core CPU; nothing else
heavy at the same time, the training stage has a wall-clock budget); prints a Markdown
section and writes it to ``benchmarks/results/demo.md`` (figures in ``demo.json``).

It clones this checkout's committed ``HEAD`` into a new folder (``--workdir``, default a
temporary one, removed afterwards unless ``--keep``), runs ``make demo`` there from
nothing (virtual environment, object database, data, training: the README's first
command) and reads back the demo's stage markers (``outputs/demo/.done/<stage>``), the two
networks' mAP (``eval/pred/summary.csv``, ``shipped/eval/pred/summary.csv``) and the grasp
summaries. The issue's bar: within 30 minutes, the shipped model's exact 10°5cm >= 50 on
the demo's test views.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.harness import machine, write_section

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "demo.md"


def exact_row(summary_csv: Path) -> dict[str, float]:
    """The exact-IoU row of an evaluation's ``summary.csv``, in percent."""
    with summary_csv.open() as f:
        for row in csv.DictReader(f):
            if row["iou_mode"] == "exact":
                return {k: round(100 * float(v), 1) for k, v in row.items() if k != "iou_mode"}
    raise ValueError(f"{summary_csv}: no exact row")


def grasps(summary_json: Path) -> str:
    d = json.loads(summary_json.read_text())
    return f"{d['n_success']} of {d['n_attempts']}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workdir", default=None, help="where to clone (default: a new temporary folder)")
    p.add_argument("--keep", action="store_true", help="keep the clone and its outputs")
    p.add_argument("--out", default=str(RESULTS))
    args = p.parse_args(argv)

    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout.strip()
    if dirty:
        print("bench_demo: the checkout has uncommitted changes; the clone runs the committed HEAD", file=sys.stderr)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                            check=True).stdout.strip()
    work = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="bench_demo_"))
    clone = work / "clone"
    if clone.exists():
        raise SystemExit(f"bench_demo: {clone} exists; pick another --workdir")
    subprocess.run(["git", "clone", "--quiet", str(ROOT), str(clone)], check=True)
    log = work / "demo.log"
    t0 = time.perf_counter()
    with log.open("w") as f:
        rc = subprocess.run(["make", "demo"], cwd=clone, stdout=f, stderr=subprocess.STDOUT).returncode
    wall = time.perf_counter() - t0
    if rc != 0:
        raise SystemExit(f"bench_demo: make demo failed ({rc}); its output is in {log}")

    demo = clone / "outputs" / "demo"
    markers = sorted((demo / ".done").iterdir(), key=lambda m: m.stat().st_mtime)  # the order they ran in
    stages = {m.name: round(json.loads(m.read_text())["seconds"]) for m in markers}
    own, shipped = exact_row(demo / "eval/pred/summary.csv"), exact_row(demo / "shipped/eval/pred/summary.csv")
    figures = {"section": "demo", "commit": commit, "machine": machine(), "wall_minutes": round(wall / 60, 1),
               "setup_seconds": round(wall - sum(stages.values())), "stages_seconds": stages,
               "own_exact": own, "shipped_exact": shipped,
               "grasps": {"own": grasps(demo / "grasp/summary.json"), "shipped": grasps(demo / "shipped/grasp/summary.json")}}
    ok_time, ok_map = wall <= 30 * 60, shipped["10deg5cm"] >= 50
    lines = [
        "## `make demo` from a fresh clone (`python -m benchmarks.bench_demo`)",
        "",
        f"Machine: {figures['machine']}. Commit {commit}, cloned and run from nothing (venv, objects, data, training).",
        "",
        f"Wall time **{figures['wall_minutes']} min** ({'within' if ok_time else 'over'} the 30-minute bar), of which "
        f"{figures['setup_seconds']} s set-up (venv and packages) and the stages below.",
        "",
        "| stage | seconds |",
        "|---|---:|",
        *[f"| {k} | {v} |" for k, v in stages.items()],
        "",
        "| network, the demo's test views | exact IoU50 | exact IoU75 | exact 5°5cm | exact 10°5cm | grasps via its twin |",
        "|---|---:|---:|---:|---:|---:|",
        f"| the demo's own (10 minutes of training) | {own['iou50']} | {own['iou75']} | {own['5deg5cm']} | "
        f"{own['10deg5cm']} | {figures['grasps']['own']} |",
        f"| shipped (`models/`) | {shipped['iou50']} | {shipped['iou75']} | {shipped['5deg5cm']} | "
        f"{shipped['10deg5cm']} | {figures['grasps']['shipped']} |",
        "",
        f"The shipped model's exact 10°5cm is {'at or above' if ok_map else 'below'} the bar of 50. The demo's own "
        "network differs from run to run (its training has a wall-clock budget).",
    ]
    text = "\n".join(lines)
    print(text)
    write_section(args.out, text, figures)
    if not args.keep and not args.workdir:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
