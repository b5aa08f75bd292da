"""``make bench``: run the benchmark scripts and assemble ``benchmarks/BENCHMARKS.md``.

Every script writes its own section to ``benchmarks/results/<topic>.md`` (with the machine,
the command and the figures); this script runs the quick ones and concatenates all
sections, so a figure in BENCHMARKS.md always comes from a script's latest output.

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
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
OUT = HERE / "BENCHMARKS.md"

# (section file stem, module, extra args); order = order in BENCHMARKS.md
QUICK = [
    ("objects", "benchmarks.bench_objects", []),
    ("generation", "benchmarks.bench_generation", []),
    ("simkinect", "benchmarks.bench_simkinect", []),
    ("iou", "benchmarks.bench_iou", []),
    ("network", "benchmarks.bench_network", []),
    ("posenet", "benchmarks.bench_posenet", []),
    ("planner", "benchmarks.bench_planner", []),
]
LONG = [
    ("posenet_tiny_result", "benchmarks.train_tiny", []),
    ("recon", "benchmarks.bench_recon", []),
    ("grasp", "benchmarks.bench_grasp", []),
]

ORDER = ["summary", "objects", "generation", "simkinect", "iou", "network", "posenet", "posenet_tiny_result",
         "recon", "recon_grasp", "grasp", "planner"]


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} logical cores, {platform.system()} {platform.release()}, Python {platform.python_version()}"


def assemble() -> Path:
    sections = {p.stem: p.read_text().strip() for p in sorted(RESULTS.glob("*.md"))}
    keys = [k for k in ORDER if k in sections] + sorted(k for k in sections if k not in ORDER)
    head = [
        "# Benchmarks",
        "",
        "Every figure below is the latest output of a script under `benchmarks/`; each section",
        "names its command and the machine it ran on, and how our setup differs from the thesis",
        "where a thesis figure stands beside ours. Assembled by `python -m benchmarks.run_all`",
        f"({time.strftime('%Y-%m-%d')}, assembled on: {machine()}).",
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
        jobs = QUICK + (LONG if args.all else [])
        if args.only:
            wanted = set(args.only.split(","))
            jobs = [j for j in QUICK + LONG if j[0] in wanted]
        env = {**os.environ, "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE")}
        for name, module, extra in jobs:
            print(f"[bench] {name}: python -m {module} {' '.join(extra)}", flush=True)
            rc = subprocess.run([sys.executable, "-m", module, *extra], env=env).returncode
            if rc != 0:
                failures.append(name)
    path = assemble()
    print(f"[bench] wrote {path}")
    if failures:
        print(f"[bench] failed: {', '.join(failures)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
