"""Grasp attempts end to end: wall time per attempt (oracle twin, antipodal baseline) and
success rates on the benchmark's grasp scenes.

``python -m benchmarks.bench_grasp`` (about two minutes) times a few attempts of each method
on the first grasp scenes of ``cache/datasets/bench`` (or, when that dataset is absent, on
scenes sampled from a small procedural database built under the cache) and writes
``benchmarks/results/grasp.md``.

``python -m benchmarks.bench_grasp --success oracle`` runs (or resumes) the full benchmark of
a method with :func:`grasp.benchmark.run_benchmark` (``--scenes``, ``--limit``, ``--cost``,
``--noisy``; attempts kept under ``cache/grasp_runs/``) and writes its summary, with the
remaining failures listed, to ``benchmarks/results/grasp_[<config>_]<method>[_<cost>][_noisy].md``
(``<config>`` the config file's stem unless it is ``default``).
"""

from __future__ import annotations

import os

from benchmarks.harness import cpu_model, pin_threads, write_section

pin_threads()  # one thread each: before numpy / torch create their pools

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
BENCH_SCENES = Path("cache/datasets/bench")

# thesis Table 2.2 and section 3.2.2, for comparison
THESIS = ("Thesis (Table 2.2, 3.2.2; its own 50 scenes): simple antipodal baseline 71.25% (clean depth), "
          "active exploration with antipodal grasping 64.38% (clean), "
          "Contact-GraspNet 74.81% (clean) / 62.60% (noisy), plane-based reconstruction twin 65.01%.")


def machine_line(load0: float, load1: float) -> str:
    import mplib
    import numpy as np
    import open3d
    import sapien
    import torch

    return (f"Machine: {cpu_model()}, {os.cpu_count()} logical cores; Python {platform.python_version()}, "
            f"numpy {np.__version__}, torch {torch.__version__}, sapien {sapien.__version__}, mplib "
            f"{mplib.__version__}, open3d {open3d.__version__}; SAPIEN renders on the CPU (lavapipe). Load average "
            f"before / after: {load0:.2f} / {load1:.2f} (other jobs share these cores: wall times are inflated "
            "when it exceeds about 1; CPU time is this process's own, all threads).")


def fallback_scenes(n: int) -> list[Path]:
    """``n`` grasp scenes sampled from a 20-model procedural database under the cache."""
    from data.objects.database import ObjectDatabase
    from data.paths import cache_dir
    from data.scenes import SamplerConfig, SceneSampler

    root = cache_dir() / "objects" / "procedural-grasp-bench-small"
    counts = {"bottle": (3, 2), "bowl": (3, 2), "can": (3, 2), "mug": (3, 2)}
    db = ObjectDatabase.build_procedural(root, seed=0, counts=counts, progress=False)
    sampler = SceneSampler(db, SamplerConfig(min_objects=5, max_objects=10))
    out = cache_dir() / "grasp_runs" / "fallback_scenes"
    paths = []
    for k in range(n):
        path = out / f"grasp_{k:05d}" / "scene.json"
        if not path.is_file():
            spec = sampler.sample_set("grasp", k, seed=0, models="all")
            spec.object_db = str(root.resolve())
            spec.save(path)
        paths.append(path)
    return paths


def scene_paths(scenes: str | None, n: int) -> tuple[list[Path], str]:
    from grasp.benchmark import find_scenes

    if scenes is not None:
        return find_scenes(scenes)[:n], str(scenes)
    if BENCH_SCENES.is_dir():
        return find_scenes(BENCH_SCENES)[:n], f"{BENCH_SCENES} (configs/data/bench.yaml)"
    return fallback_scenes(n), "scenes sampled from a 20-model procedural database (bench dataset absent)"


def time_method(method: str, paths: list[Path], attempts: int, config) -> dict:
    """Run ``attempts`` attempts of ``method`` (in scene order) and time each."""
    from data.scene_spec import SceneSpec
    from grasp.benchmark import DatabaseResolver, run_attempt
    from grasp.panda_assets import PandaAssets

    resolve = DatabaseResolver()
    assets = PandaAssets.ensure(config.world.robot.tcp_offset)
    rows = []
    warm = None
    if method == "antipodal":
        # the renderer's pipelines are built once per process (lavapipe: 10-20 s); not an attempt's cost
        from grasp.world import keep_renderer_warm

        t0 = time.perf_counter()
        keep_renderer_warm()
        warm = time.perf_counter() - t0
    for path in paths:
        spec = SceneSpec.load(path)
        for obj in spec.objects:
            if len(rows) == attempts:
                break
            c0, t0 = time.process_time(), time.perf_counter()
            outcome, _ = run_attempt(spec, obj.instance_id, method, config, resolve(spec), assets=assets)
            rows.append({"wall": time.perf_counter() - t0, "cpu": time.process_time() - c0,
                         "success": outcome.success, "reason": outcome.reason, "sim": outcome.sim_time_s,
                         "timings": outcome.timings})
    return {"rows": rows, "warmup_s": warm}


def timing_section(args: argparse.Namespace) -> str:
    from grasp.config import load_config

    config = load_config(args.config)
    paths, where = scene_paths(args.scenes, 3)
    load0 = os.getloadavg()[0]
    results = {m: time_method(m, paths, n, config) for m, n in (("oracle", args.oracle_attempts),
                                                                  ("antipodal", args.antipodal_attempts))}
    load1 = os.getloadavg()[0]
    lines = ["## Grasp attempts: time per attempt", "", machine_line(load0, load1), "",
             f"Scenes: the first objects of {where}; config {args.config}. Each attempt builds a fresh world, "
             "plans and executes (pre-grasp, approach, close, lift 0.2 m, hold 1 s) and judges it; the "
             "antipodal baseline also renders and fuses four RGB-D views (640x480).", "",
             "| method | attempts | success | wall s / attempt (mean) | median | max | CPU s / attempt (mean) "
             "| simulated s / attempt |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for method, res in results.items():
        rows = res["rows"]
        wall = [r["wall"] for r in rows]
        cpu = [r["cpu"] for r in rows]
        lines.append(f"| {method} | {len(rows)} | {sum(r['success'] for r in rows)} | {statistics.fmean(wall):.2f} | "
                     f"{statistics.median(wall):.2f} | {max(wall):.2f} | {statistics.fmean(cpu):.2f} | "
                     f"{statistics.fmean(r['sim'] for r in rows):.1f} |")
    lines += ["", "Where the wall time goes (mean seconds per attempt):", "",
              "| method | world | cloud / explore | plan | execute |", "| --- | ---: | ---: | ---: | ---: |"]
    for method, res in results.items():
        rows = res["rows"]

        def mean(key: str, rows: list = rows) -> float:
            return statistics.fmean(r["timings"].get(key, 0.0) for r in rows)

        lines.append(f"| {method} | {mean('world_s'):.2f} | {mean('cloud_s') + mean('explore_s'):.2f} | "
                     f"{mean('plan_s'):.2f} | {mean('execute_s'):.2f} |")
    warm = results["antipodal"]["warmup_s"]
    if warm is not None:
        lines += ["", f"Once per process, not counted above: the CPU renderer's first picture took {warm:.1f} s."]
    return "\n".join(lines) + "\n"


def exploration_lines(outcomes: list[dict]) -> list[str]:
    """What the active-exploration baseline did (its ``extra["active"]`` records), or nothing."""
    active = [o for o in outcomes if "active" in o.get("extra", {})]
    if not active:
        return []
    moved = [o for o in active if o["extra"]["active"]["steps"]]
    stops: dict[str, list[int]] = {}
    for o in active:
        n = stops.setdefault(o["extra"]["active"]["stop"] or "?", [0, 0])
        n[0] += 1
        n[1] += int(o["success"])
    steps = sum(o["extra"]["active"]["steps"] for o in active)
    refused = sum(o["extra"]["active"]["steps_refused"] for o in active)
    text = (f"Exploration: {len(moved)} of {len(active)} attempts moved the arm ({steps} steps, {refused} refused "
            f"as colliding; {sum(o['success'] for o in moved)} of them succeeded")
    if moved:
        text += (f"; {statistics.fmean(o['extra']['active']['optimise_s'] for o in moved):.1f} s of optimisation and "
                 f"{statistics.fmean(o['wall_s'] for o in moved):.1f} s in all per attempt that moved")
    text += "). Why exploring stopped (attempts, successes): " + ", ".join(
        f"{k} {v[0]} ({v[1]})" for k, v in sorted(stops.items(), key=lambda kv: -kv[1][0])) + "."
    return ["", text]


def success_section(args: argparse.Namespace) -> tuple[str, str, dict]:
    """(result tag, Markdown section, figures: ``success_rate`` in percent, ``attempts``,
    ``by_category``, ``failures``, seconds per attempt) of one method's full benchmark."""
    from data.paths import cache_dir
    from grasp.benchmark import read_attempts, run_benchmark
    from grasp.config import load_config

    method = args.success
    config = load_config(args.config).with_overrides(cost=args.cost, noisy=True if args.noisy else None)
    scenes = args.scenes or str(BENCH_SCENES)
    stem = Path(args.config).stem
    tag = (("" if stem == "default" else f"{stem}_") + method + (f"_{args.cost}" if args.cost else "")
           + ("_noisy" if args.noisy else "") + (f"_{Path(args.twins).name}" if args.twins else ""))
    out = Path(args.out) if args.out else cache_dir() / "grasp_runs" / f"{tag}_{config.digest(method)}"
    before = len(read_attempts(out / "attempts.jsonl")) if (out / "attempts.jsonl").is_file() else 0
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    summary = run_benchmark(scenes, method, config, out, twins=args.twins, progress=True, limit=args.limit)
    elapsed = time.perf_counter() - t0
    load1 = os.getloadavg()[0]
    outcomes = [r["outcome"] for r in read_attempts(out / "attempts.jsonl") if r["variant"] == summary.variant]
    failures = [o for o in outcomes if not o["success"]]
    lines = [summary.to_markdown().rstrip(), "", machine_line(load0, load1),
             f"Scenes: {scenes}; config {args.config}" + (f", cost {args.cost}" if args.cost else "")
             + (", SimKinect depth" if args.noisy else "") + f"; attempts in {out}; this call ran {elapsed:.0f} s"
             + (" and made no new attempt (all were cached: the load average above is this call's, the seconds "
                "per attempt are those of the runs that made them)." if len(read_attempts(out / "attempts.jsonl"))
                == before else "."),
             *exploration_lines(outcomes), "", THESIS, "", "Failures:", "",
             "| scene | target | category | reason | what |", "| --- | ---: | --- | --- | --- |"]
    for o in failures:
        what = o["message"].split(" ({")[0].replace("|", "/")[:140]
        lines.append(f"| {o['scene_id']} | {o['target_id']} | {o['category']} | {o['reason']} | {what} |")
    figures = {
        "method": method, "cost": config.antipodal.cost, "noisy": bool(args.noisy), "scenes": summary.n_scenes,
        "attempts": summary.n_attempts, "successes": summary.n_success,
        "success_rate": round(100 * summary.n_success / max(summary.n_attempts, 1), 2),
        "by_category": {c: {"attempts": int(v["attempts"]), "success_rate": round(100 * v["rate"], 2)}
                        for c, v in summary.per_category.items()},
        "failures": dict(summary.reasons), "seconds_per_attempt": {"mean": round(summary.mean_s, 2),
                                                                   "median": round(summary.median_s, 2)},
        "config_digest": summary.config_digest, "machine": cpu_model(), "load": [round(load0, 2), round(load1, 2)],
    }
    return tag, "\n".join(lines) + "\n", figures


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_grasp", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="configs/grasp/default.yaml")
    parser.add_argument("--scenes", default=None, help="scene folder or glob (default: cache/datasets/bench)")
    parser.add_argument("--oracle-attempts", type=int, default=8)
    parser.add_argument("--antipodal-attempts", type=int, default=4)
    parser.add_argument("--success", choices=("oracle", "recon", "antipodal", "explore"), default=None,
                        help="run the full benchmark of this method instead of the timing run")
    parser.add_argument("--twins", default=None, help="reconstructed twins (recon)")
    parser.add_argument("--limit", type=int, default=None, help="first N scenes only (--success)")
    parser.add_argument("--cost", choices=("between_fingers", "contact_patch"), default=None)
    parser.add_argument("--noisy", action="store_true", help="SimKinect depth (antipodal, explore)")
    parser.add_argument("--out", default=None, help="attempts folder (--success; default under cache/grasp_runs)")
    parser.add_argument("--no-write", action="store_true", help="print only; do not update the results file")
    args = parser.parse_args(argv)
    if args.success:
        tag, text, figures = success_section(args)
        path = RESULTS / f"grasp_{tag}.md"
    else:
        text, figures = timing_section(args), None
        path = RESULTS / "grasp.md"
    print(text)
    if not args.no_write:
        write_section(path, text, figures)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
