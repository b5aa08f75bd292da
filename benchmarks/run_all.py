"""``make bench``: run the benchmark scripts and assemble ``benchmarks/BENCHMARKS.md``.

Every script writes its own section to ``benchmarks/results/<topic>.md`` (with the machine,
the command and the figures) and its figures to ``<topic>.json``
(:func:`benchmarks.harness.write_section`); this script runs the quick ones of the registry
(:data:`SECTIONS`) and concatenates all sections, so a figure in BENCHMARKS.md always comes
from a script's latest output.

The long experiments (training the tiny model for 30 minutes, the 50-scene grasp
benchmark, reconstruction of the 30 test scenes) are not rerun by default: they are run
with their own commands, named in their sections, and ``--all`` runs them too.

    python -m benchmarks.run_all              # quick benchmarks + assemble
    python -m benchmarks.run_all --assemble   # only assemble the existing sections
    python -m benchmarks.run_all --all        # everything (hours on a 2-core CPU)
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from benchmarks.harness import machine

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
OUT = HERE / "BENCHMARKS.md"

SHIPPED = "models/ffb6d_8obb_tabletop.pt"
TINY = "outputs/posenet/tiny/model.pt"  # the bundle `python -m benchmarks.train_tiny` exports


@dataclass(frozen=True)
class Section:
    """One section of BENCHMARKS.md: ``results/<name>.md`` (and ``.json``), written by
    ``python -m <module> <args>``; ``long`` ones (training, 50-scene benchmarks: hours on
    a 2-core CPU) run only with ``--all`` or ``--only``."""

    name: str
    module: str
    args: tuple[str, ...] = ()
    long: bool = False


# The registry, in the order of BENCHMARKS.md.
SECTIONS: tuple[Section, ...] = (
    Section("objects", "benchmarks.bench_objects"),
    Section("generation", "benchmarks.bench_generation"),
    Section("simkinect", "benchmarks.bench_simkinect"),
    Section("iou", "benchmarks.bench_iou"),
    Section("network", "benchmarks.bench_network"),
    Section("posenet", "benchmarks.bench_posenet"),
    Section("posenet_trained", "benchmarks.bench_posenet",
            ("--bundle", SHIPPED, "--frames", "cache/datasets/bench/test", "--sizes", "tiny",
             "--out", "benchmarks/results/posenet_trained.md"), long=True),
    # The 30-minute row: tiny.yaml trained on its own (the shipped run's step-1240 checkpoint
    # is the same state only on a machine where 1240 steps fit in 30 minutes).
    Section("posenet_tiny_result", "benchmarks.train_tiny", (), long=True),
    # The shipped run (<= 2 h).
    Section("posenet_shipped_result", "benchmarks.train_tiny",
            ("--config", "configs/posenet/shipped.yaml", "--name", "shipped", "--export", SHIPPED), long=True),
    # The shipped and the tiny bundle through Predictor, the tabletop prior off and on.
    Section("posenet_shipped_tabletop", "benchmarks.bench_tabletop", (), long=True),
    Section("posenet_tiny_tabletop", "benchmarks.bench_tabletop", ("--bundle", TINY, "--name", "tiny"), long=True),
    # The prior's sensor gains (its TabletopPrior defaults), measured on training frames.
    Section("tabletop_calibration", "benchmarks.calibrate_tabletop", (), long=True),
    # Top-down vs all views on the shipped pipeline's predictions (bench_tabletop's, prior on).
    Section("views", "benchmarks.bench_views", ("--results", "outputs/tabletop/shipped/on"), long=True),
    Section("failures", "benchmarks.bench_failures", ("--bundle", SHIPPED), long=True),
    Section("failures_tiny", "benchmarks.bench_failures",
            ("--bundle", TINY, "--out", "benchmarks/results/failures_tiny.md",
             "--json", "benchmarks/results/failures_tiny.json"), long=True),
    Section("recon", "benchmarks.bench_recon", ("--study",), long=True),
    Section("refine", "benchmarks.bench_refine", (), long=True),
    Section("demo", "benchmarks.bench_demo", (), long=True),
    # The shipped network's twins with recon's defaults (top-down and all views fused), as the
    # thesis builds them, and the plane baseline on the network's and on ground-truth
    # segmentation: the same 30 scenes.
    Section("twin_grasp_30", "benchmarks.bench_twin_grasp",
            ("--scenes", "30", "--variants",
             "ffb6d+refine+recover+cover,ffb6d-all+refine+recover+cover,ffb6d+refine,planes-ffb6d,planes",
             "--bundle", SHIPPED, "--result", "benchmarks/results/twin_grasp_30.md"), long=True),
    # The shipped bundle with its tabletop prior: the network's twins again, the section above
    # keeping the prior-off bundle's rows (cache key 820c4e0b) and the plane baselines. Its
    # latest run is of the format-1.1 bundle (first prior, key b5ded0b4; see its section).
    Section("twin_grasp_30_tabletop", "benchmarks.bench_twin_grasp",
            ("--scenes", "30", "--variants",
             "ffb6d+refine+recover+cover,ffb6d-all+refine+recover+cover,ffb6d+refine",
             "--bundle", SHIPPED, "--result", "benchmarks/results/twin_grasp_30_tabletop.md"), long=True),
    # The same twins from the 30-minute tiny network (issue 15: what the cover buys on its own).
    Section("twin_grasp_30_tiny", "benchmarks.bench_twin_grasp",
            ("--scenes", "30", "--variants", "ffb6d+refine+recover+cover,ffb6d+refine", "--bundle", TINY,
             "--result", "benchmarks/results/twin_grasp_30_tiny.md"), long=True),
    Section("twin_grasp", "benchmarks.bench_twin_grasp",
            ("--scenes", "10", "--variants", "ffb6d+refine,ffb6d+refine+recover,ffb6d+refine+recover+cover",
             "--bundle", SHIPPED), long=True),
    Section("grasp_oracle_contact_patch", "benchmarks.bench_grasp",
            ("--success", "oracle", "--cost", "contact_patch"), long=True),
    Section("grasp_oracle_between_fingers", "benchmarks.bench_grasp",
            ("--success", "oracle", "--cost", "between_fingers", "--limit", "20"), long=True),
    Section("grasp_antipodal_contact_patch", "benchmarks.bench_grasp",
            ("--success", "antipodal", "--cost", "contact_patch"), long=True),
    Section("grasp_antipodal_contact_patch_noisy", "benchmarks.bench_grasp",
            ("--success", "antipodal", "--cost", "contact_patch", "--noisy"), long=True),
    Section("grasp_antipodal_between_fingers", "benchmarks.bench_grasp",
            ("--success", "antipodal", "--cost", "between_fingers", "--limit", "20"), long=True),
    # Active exploration with antipodal grasping (thesis 2.4, [KSP+15]), clean and SimKinect depth.
    # (the sampler's default cost, contact_patch: results grasp_explore[_noisy].json)
    Section("grasp_explore", "benchmarks.bench_grasp", ("--success", "explore"), long=True),
    Section("grasp_explore_noisy", "benchmarks.bench_grasp", ("--success", "explore", "--noisy"), long=True),
    # Contact-GraspNet with the pretrained weights (thesis Table 2.2), clean and SimKinect depth.
    Section("grasp_cgn", "benchmarks.bench_cgn", ("--only", "clean"), long=True),
    Section("grasp_cgn_noisy", "benchmarks.bench_cgn", ("--only", "noisy"), long=True),
    # The twin methods on the 50 grasp scenes (rendered from 11 views), then every method there in one table.
    Section("twin_grasp_grasp50", "benchmarks.bench_twin_grasp",
            ("--set", "grasp", "--scenes", "50", "--variants",
             "ffb6d+refine+recover+cover,ffb6d-all+refine+recover+cover,planes",
             "--bundle", SHIPPED, "--result", "benchmarks/results/twin_grasp_grasp50.md"), long=True),
    # The top-down twin rerun on its own after a change to it; its row replaces the one above in the table.
    Section("twin_grasp_grasp50_topdown", "benchmarks.bench_twin_grasp",
            ("--set", "grasp", "--scenes", "50", "--variants", "ffb6d+refine+recover+cover", "--bundle", SHIPPED,
             "--result", "benchmarks/results/twin_grasp_grasp50_topdown.md"), long=True),
    Section("grasp_scenes_50", "benchmarks.table_grasp50"),
    Section("grasp", "benchmarks.bench_grasp"),
    Section("planner", "benchmarks.bench_planner"),
)
ORDER = [s.name for s in SECTIONS]

# Where each figure of the thesis that the issues ask for stands in this file (section titles).
THESIS_INDEX = [
    ("Table 3.2 (pose mAP on the SAPIEN dataset, predicted and GT segmentation, both IoU modes)",
     "FFB6D-8OBB tiny: trained <= 30 min on a CPU"),
    ("Table 3.2, the shipped network with the tabletop prior (Predictor, predicted segmentation)",
     "Tabletop prior on the shipped network"),
    ("Figure 3.11 (top-down view vs all views)", "Top-down view vs all views"),
    ("3.3.6 twin grasp success (46.36 %), 3.2.2 plane-based twin (65.01 %)", "Grasping through reconstructed twins"),
    ("3.3.6 reconstruction: scene Chamfer, 4 of 30 unstable", "Scene reconstruction"),
    ("Table 2.2 (simple antipodal baseline 71.25 %, CGN 74.81 % / 62.60 %)", "Grasp benchmark: antipodal"),
    ("Table 2.2 (active exploration with antipodal grasping 64.38 %)", "Grasp benchmark: explore"),
    ("Table 2.2 and 3.2.2 side by side: every method on the same 50 grasp scenes, twins included",
     "Every grasp method on the 50 grasp scenes"),
    ("2.2.4 SimKinect (CUDA 16 ms per image, sequential ~2 s)", "SimKinect"),
    ("3.3.4 NOCS 3D IoU bug", "3D IoU"),
]


def assemble() -> Path:
    """Write BENCHMARKS.md from the sections under ``results/``; it reads them and writes
    nothing else (a section without its figures' JSON is named on stderr: rerun its script)."""
    sections = {p.stem: p.read_text().strip() for p in sorted(RESULTS.glob("*.md"))}
    missing = [name for name in sections if not (RESULTS / f"{name}.json").is_file()]
    if missing:
        print(f"[bench] sections without their figures' JSON (rerun their scripts): {', '.join(missing)}",
              file=sys.stderr)
    keys = [k for k in ORDER if k in sections] + sorted(k for k in sections if k not in ORDER)
    head = [
        "# Benchmarks",
        "",
        "Every figure below is the latest output of a script under `benchmarks/`; each section",
        "names its command and the machine it ran on, and how our setup differs from the thesis",
        "where a thesis figure stands beside ours. Assembled by `python -m benchmarks.run_all`",
        f"({time.strftime('%Y-%m-%d')}, assembled on: {machine()}, {platform.system()} {platform.release()}).",
        "",
        "No GPU was lent to the sessions that produced these figures: every number is from the",
        "2-core CPU machine each section names (GPU targets are left unmeasured, not estimated).",
        "",
        "| thesis figure | section |",
        "|---|---|",
        *[f"| {fig} | {sec} |" for fig, sec in THESIS_INDEX],
        "",
    ]
    body = []
    for k in keys:
        body += [sections[k], ""]
    OUT.write_text("\n".join(head + body).rstrip() + "\n")
    return OUT


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--assemble", action="store_true", help="only assemble the existing sections")
    parser.add_argument("--all", action="store_true", help="also run the long experiments")
    parser.add_argument("--only", default=None, help="comma-separated section names to run")
    args = parser.parse_args(argv)
    failures = []
    if not args.assemble:
        jobs = [s for s in SECTIONS if args.all or not s.long]
        if args.only:
            wanted = set(args.only.split(","))
            unknown = wanted - set(ORDER)
            if unknown:
                parser.error(f"--only: unknown sections {sorted(unknown)}; choose from {ORDER}")
            jobs = [s for s in SECTIONS if s.name in wanted]
        env = {**os.environ, "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE")}
        for job in jobs:
            print(f"[bench] {job.name}: python -m {job.module} {' '.join(job.args)}", flush=True)
            rc = subprocess.run([sys.executable, "-m", job.module, *job.args], env=env).returncode
            if rc != 0:
                failures.append(job.name)
    path = assemble()
    print(f"[bench] wrote {path}")
    if failures:
        print(f"[bench] failed: {', '.join(failures)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
