"""One table of every grasp method on the 50 grasp scenes (thesis Table 2.2 and 3.2.2).

    python -m benchmarks.table_grasp50

Reads the figures the grasp benchmarks already wrote (nothing is rerun):

* ``grasp_oracle_contact_patch``, ``grasp_antipodal_contact_patch[_noisy]``
  and ``grasp_explore[_noisy]`` (``python -m benchmarks.bench_grasp``),
  ``grasp_cgn[_noisy]`` (``python -m benchmarks.bench_cgn``): the methods that observe the
  scene (the shoulder camera's view; the antipodal baselines add gripper-camera views),
  every object the target once;
* ``twin_grasp_grasp50`` (``python -m benchmarks.bench_twin_grasp --set grasp --scenes 50``):
  the twin methods on the same 50 scenes, rendered from 11 views (top-down, or all fused),
  SimKinect depth, plan in the twin and replay the joint trajectory in the scene; a variant
  rerun on its own into ``twin_grasp_grasp50_topdown`` replaces its row (:data:`TWIN_SOURCES`).

and writes ``benchmarks/results/grasp_scenes_50.md`` and ``.json`` (``{"rows": [{"method",
"input", "attempts", "success_rate" (percent), "per_category" (percent), "seconds_per_attempt",
"thesis", "source"}]}``). A method whose results are missing is named on stderr and left out.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from benchmarks.harness import write_section

RESULTS = Path(__file__).resolve().parent / "results"
OUT = RESULTS / "grasp_scenes_50.md"
CATEGORIES = ("bottle", "bowl", "can", "mug")

# (results name, method, input, thesis figure) of the methods that observe the scene
OBSERVING = (
    ("grasp_oracle_contact_patch", "oracle twin (ground-truth scene, trajectory replay)", "ground truth", "-"),
    ("grasp_antipodal_contact_patch", "antipodal sampling on the cloud (2.3)",
     "clean depth, shoulder + 3 gripper views", "71.25 %"),
    ("grasp_antipodal_contact_patch_noisy", "antipodal sampling on the cloud (2.3)",
     "SimKinect depth, shoulder + 3 gripper views", "-"),
    ("grasp_explore", "active exploration + antipodal sampling (2.4)",
     "clean depth, views by trajectory optimisation", "64.38 %"),
    ("grasp_explore_noisy", "active exploration + antipodal sampling (2.4)",
     "SimKinect depth, views by trajectory optimisation", "-"),
    ("grasp_cgn", "Contact-GraspNet, pretrained (2.5)", "clean depth, shoulder view", "74.81 %"),
    ("grasp_cgn_noisy", "Contact-GraspNet, pretrained (2.5)", "SimKinect depth, shoulder view", "62.60 %"),
)
TWIN_THESIS = {"ffb6d": "46.36 % (its 30 test scenes)", "planes": "65.01 %"}
TWIN_SOURCES = ("twin_grasp_grasp50", "twin_grasp_grasp50_topdown")
"""The twin sections on these scenes, in order; a later one's row of a twin variant replaces
an earlier one's (a variant rerun on its own after a change to it). Only the first is required."""


def _bench_grasp_row(results: Path, name: str) -> dict | None:
    """Figures of a ``bench_grasp`` (or ``bench_cgn``) section in ``results``: its
    per-category table and its seconds line; None when it is missing."""
    js, md = results / f"{name}.json", results / f"{name}.md"
    if not js.is_file() or not md.is_file():
        return None
    data = json.loads(js.read_text())
    if "success_rate" in data:  # bench_cgn's figures, and bench_grasp's since it writes them
        rate = 100 * data["successes"] / data["attempts"] if "successes" in data else data["success_rate"]
        return {"attempts": data["attempts"], "success_rate": rate,
                "per_category": {c: v["success_rate"] for c, v in data["by_category"].items()},
                "seconds_per_attempt": data["seconds_per_attempt"]["mean"]}
    table = next(t for t in data["tables"] if t["columns"][:2] == ["category", "attempts"])
    rows = {r["category"].strip("*"): r for r in table["rows"]}
    seconds = re.search(r"Seconds per attempt: mean ([0-9.]+)", md.read_text())
    return {"attempts": rows["all"]["attempts"], "success_rate": rows["all"]["rate"],
            "per_category": {c: rows[c]["rate"] for c in CATEGORIES if c in rows},
            "seconds_per_attempt": float(seconds.group(1)) if seconds else None}


def collect(results: Path = RESULTS) -> tuple[list[dict], list[str]]:
    """(rows, names of the results that are missing) from the sections in ``results``."""
    rows, missing = [], []
    for name, method, inp, thesis in OBSERVING:
        figures = _bench_grasp_row(results, name)
        if figures is None:
            missing.append(name)
            continue
        rows.append({"method": method, "input": inp, **figures, "thesis": thesis, "source": name})
    if not (results / f"{TWIN_SOURCES[0]}.json").is_file():
        missing.append(TWIN_SOURCES[0])
    twins: dict[str, tuple[str, dict]] = {}  # variant -> (section, row); a later section's row replaces
    for name in TWIN_SOURCES:
        path = results / f"{name}.json"
        if path.is_file():
            for r in json.loads(path.read_text())["rows"]:
                twins[r["twin"]] = (name, r)
    for name, r in twins.values():
        views = "11 views fused" if r["views"] == "all" else "top-down view"
        seg = "" if r.get("segmentation") != "ground truth" else ", ground-truth segmentation"
        rows.append({"method": r["label"], "input": f"SimKinect depth, {views}{seg}", "attempts": r["attempts"],
                     "success_rate": 100 * r["successes"] / r["attempts"] if "successes" in r else r["success_rate"],
                     "per_category": r["per_category"],
                     "seconds_per_attempt": r["seconds_per_attempt"], "thesis": TWIN_THESIS.get(r["twin"], "-"),
                     "source": f"{name}:{r['twin']}"})
    return rows, missing


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", type=Path, default=RESULTS, help="folder of the benchmarks' sections and figures")
    ap.add_argument("--out", type=Path, default=OUT, help="Markdown section to write (its figures beside it, .json)")
    args = ap.parse_args(argv)
    rows, missing = collect(args.results)
    for name in missing:
        print(f"table_grasp50: no results for {name} (run its benchmark first); left out", file=sys.stderr)
    lines = [
        "## Every grasp method on the 50 grasp scenes (`python -m benchmarks.table_grasp50`)",
        "",
        "The same 50 scenes (`configs/data/bench.yaml`, set `grasp`: procedural models of both splits), every "
        "object the target once, success judged by the same criteria (thesis 2.2.3). Contact-GraspNet sees the "
        "shoulder camera only; the simple antipodal baseline adds three gripper-camera views around the target, "
        "active exploration the gripper camera at home and the views its optimiser chooses; twin methods "
        "reconstruct from the scenes rendered from 11 views "
        "(`configs/data/bench_grasp_views.yaml`), plan in the twin and replay the joint trajectory in the scene. "
        "Figures are read from each method's own section in this file (its command and machine are there; "
        "`section` names its results file); seconds per attempt are wall seconds on the machine each ran on.",
        "",
        "| method | input | attempts | success | bottle / bowl / can / mug | s per attempt | thesis | section |",
        "|---|---|---:|---:|---|---:|---|---|",
    ]
    for r in rows:
        cats = " / ".join(f"{r['per_category'][c]:.0f}%" if c in r["per_category"] else "-" for c in CATEGORIES)
        sec = "-" if r["seconds_per_attempt"] is None else f"{r['seconds_per_attempt']:.1f}"
        lines.append(f"| {r['method']} | {r['input']} | {r['attempts']} | **{r['success_rate']:.1f}%** | {cats} | "
                     f"{sec} | {r['thesis']} | `{r['source'].split(':')[0]}` |")
    text = "\n".join(lines) + "\n"
    write_section(args.out, text, {"rows": rows, "missing": missing})
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
