"""Dataset generation throughput at 640x480: render, label, SimKinect, write.

Times the stages of ``data.generate.render_scene_views`` on real scenes of the demo-size
object database, view by view, in one process:

* ``render``: SAPIEN picture (lavapipe on CPU) -> RGB, depth, masks;
* ``label``: 9-DoF labels, NOCS coordinate map, handle visibility;
* ``noise``: SimKinect;
* ``write``: PNG encoding + atomic writes of the frame's files.

and the end-to-end frames/s of ``python -m data generate`` with 1 and 2 processes
(``--shard i/2``), which is how a 2-core machine is used.

    python -m benchmarks.bench_generation [--views 40] [--no-write]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from benchmarks.harness import cpu_model, write_section

RESULTS = Path(__file__).resolve().parent / "results" / "generation.md"


def machine() -> str:
    return f"{cpu_model()}, {os.cpu_count()} logical cores, Python {platform.python_version()}"


def stage_times(n_views: int) -> dict[str, float]:
    """Median milliseconds per stage over ``n_views`` views of two scenes."""
    from data.config import DatasetConfig
    from data.generate import open_object_db
    from data.nocs_format import write_frame
    from data.render import SceneRenderer
    from data.scenes import SceneSampler
    from data.simkinect import add_kinect_noise
    from data.viewpoints import camera_poses, interleave

    cfg = DatasetConfig.from_yaml(Path(__file__).resolve().parents[1] / "configs/data/demo.yaml")
    db = open_object_db(cfg, progress=False)
    sampler = SceneSampler(db, cfg.sampler, cfg.physics)
    poses = camera_poses(cfg.viewpoints)
    views = interleave(len(poses), n_views)
    times: dict[str, list[float]] = {"render": [], "label": [], "noise": [], "write": []}
    tmp = Path(tempfile.mkdtemp(prefix="bench_gen_"))
    try:
        for k in range(2):
            spec = sampler.sample_set("bench", k, 0, "all")
            r = SceneRenderer(spec, db, cfg.render, cfg.physics)
            r.render_view(poses[0])  # warm-up (shader compilation)
            for v in views:
                t0 = time.perf_counter()
                r.render_view(poses[v])
                t1 = time.perf_counter()
                frame = r.render_frame(poses[v], f"{v:04d}")  # renders again, then labels
                t2 = time.perf_counter()
                fb = float(frame.intrinsics[0, 0]) * cfg.noise.baseline_m
                frame.depth_noisy = add_kinect_noise(frame.depth, np.random.default_rng(v), focal_baseline=fb)
                t3 = time.perf_counter()
                write_frame(tmp / spec.scene_id, frame.frame_id, frame, png_compression=cfg.png_compression)
                t4 = time.perf_counter()
                times["render"].append(t1 - t0)
                times["label"].append(max((t2 - t1) - (t1 - t0), 0.0))
                times["noise"].append(t3 - t2)
                times["write"].append(t4 - t3)
            del r
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {k: 1000 * statistics.median(v) for k, v in times.items()}


def end_to_end(n_views: int, processes: int) -> tuple[float, int]:
    """Frames/s of ``python -m data generate`` on 2 scenes x ``n_views`` with ``processes`` shards."""
    root = Path(__file__).resolve().parents[1]
    demo = yaml.safe_load((root / "configs/data/demo.yaml").read_text())
    demo["sets"] = {"bench": {"count": 2 * processes, "models": "all", "views": n_views}}
    tmp = Path(tempfile.mkdtemp(prefix="bench_gen_e2e_"))
    try:
        cfg = tmp / "cfg.yaml"
        cfg.write_text(yaml.safe_dump(demo))
        # scene sampling is not part of the frame rate: sample first
        base = [sys.executable, "-m", "data", "generate", "--config", str(cfg), "--out", str(tmp / "out"), "--no-progress"]
        env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
        subprocess.run(base + ["--sets", "bench", "--scenes-only"], check=True, env=env, capture_output=True)
        t0 = time.perf_counter()
        procs = [subprocess.Popen(base + ["--shard", f"{i}/{processes}"], env=env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL) for i in range(processes)]
        for p in procs:
            if p.wait() != 0:
                raise RuntimeError("generation failed")
        dt = time.perf_counter() - t0
        n = len(list((tmp / "out").rglob("*_meta.json")))
        return n / dt, n
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, default=40, help="views per scene")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    st = stage_times(args.views)
    fps1, n1 = end_to_end(args.views, 1)
    fps2, n2 = end_to_end(args.views, 2)
    # A run pays once per process for start-up (imports, renderer warm-up ~10 s) and per scene
    # for its set-up; a long generation pays only the per-frame cost. The marginal rate
    # between a run and one with 3x the views per scene is that steady-state rate.
    long_views = 3 * args.views
    t1 = n1 / fps1
    fps1_long, n1_long = end_to_end(long_views, 1)
    fps2_long, n2_long = end_to_end(long_views, 2)
    t1_long = n1_long / fps1_long
    marginal1 = (n1_long - n1) / max(t1_long - t1, 1e-9)
    marginal2 = (n2_long - n2) / max(n2_long / fps2_long - n2 / fps2, 1e-9)
    load1 = os.getloadavg()[0]
    total = sum(st.values())
    lines = [
        "## Dataset generation (640x480, render + labels + SimKinect + PNG writes)",
        "",
        f"Machine: {machine()}. Load average before / after: {load0:.2f} / {load1:.2f}. "
        f"Command: `python -m benchmarks.bench_generation --views {args.views}`; demo-size database "
        "(`configs/data/demo.yaml`), default shader with one shadow-casting light.",
        "",
        "| stage (one process) | ms / frame (median) |",
        "|---|---:|",
        *[f"| {k} | {v:.1f} |" for k, v in st.items()],
        f"| **sum** | **{total:.1f}** ({1000 / total:.1f} frames/s) |",
        "",
        "| `python -m data generate`, end to end (2 scenes per process) | frames | frames/s "
        "| frames | frames/s | steady state, frames/s |",
        "|---|---:|---:|---:|---:|---:|",
        f"| 1 process | {n1} | {fps1:.2f} | {n1_long} | {fps1_long:.2f} | {marginal1:.2f} |",
        f"| 2 processes (`--shard 0/2`, `--shard 1/2`) | {n2} | {fps2:.2f} | {n2_long} | {fps2_long:.2f} "
        f"| {marginal2:.2f} |",
        "",
        f"Runs of {args.views} and {long_views} views per scene; the steady state is the marginal rate "
        "between them (start-up and per-scene set-up excluded), what a long generation runs at. "
        "Target (issue 2): at least 8 frames/s end to end on this 2-core machine. The thesis gives no "
        "generation rate. The full thesis dataset (80 x 1201 + 30 x 121 frames) at the 2-process steady "
        f"rate takes {(80 * 1201 + 30 * 121) / max(marginal2, 1e-9) / 3600:.1f} h here; shard it over a cluster "
        "(`scripts/slurm/generate.sbatch`).",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.no_write:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        write_section(RESULTS, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
