"""Grasping through reconstructed twins (thesis 3.3.6 and 3.2.2), with trajectory transfer.

    python -m benchmarks.bench_twin_grasp [--scenes 10] [--bundle outputs/posenet/tiny/model.pt]
    python -m benchmarks.bench_twin_grasp --scenes 30 --variants ffb6d,ffb6d+refine,planes \
        --result benchmarks/results/twin_grasp_30.md          # the thesis's 30 test scenes

For the first ``--scenes`` test scenes of ``cache/datasets/bench`` (``--set grasp``: the 50 grasp
scenes of the grasp baselines, rendered by ``configs/data/bench_grasp_views.yaml``; top-down view unless named, SimKinect
depth, open set: only train-split models in the matching database), each twin variant is

1. reconstructed with ``python -m recon`` (the command is printed), then
2. grasped object by object with ``grasp.benchmark.run_benchmark(method="recon")``: plan and
   execute in the twin; when that succeeds, replay the same joint trajectory in the original
   scene and judge it there (success as thesis 2.2.3).

Variants:

* ``ffb6d``: the exported FFB6D-8OBB bundle (default: the tiny model of
  ``benchmarks.train_tiny``), CAD matching with 3-DoF rescaling and table support, as the
  thesis (its 46.36 %);
* ``ffb6d+refine``: the same with the physical refinement (thesis 4.2's proposal, this work);
* ``ffb6d-all+refine``: detections of all 11 test views fused (thesis 4.1's multi-view
  direction), then refined;
* ``planes``: the plane-based baseline of 3.2.1 on ground-truth segmentation (its pose is its
  own; thesis 65.01 % on its 50 scenes).
* ``planes-ffb6d``: the same baseline on the network's segmentation (each detection's class
  and dense instance points; its pose is not used), the same input as the FFB6D twins.

Attempts are kept under ``cache/twin_grasp/first<N>/<variant>[@<bundle stem>-<8 hex of its SHA-1>]/`` (a rerun
resumes; another bundle gets its own folder); writes
``benchmarks/results/twin_grasp.md``.
"""

from __future__ import annotations

import os

from benchmarks.harness import cpu_model, pin_threads, write_section

pin_threads()  # one thread each: before numpy / torch create their pools

import argparse  # noqa: E402
import functools  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import shlex  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RESULT = REPO / "benchmarks" / "results" / "twin_grasp.md"
TEST_SCENES = REPO / "cache" / "datasets" / "bench" / "test"
# The 50 grasp scenes of the Table 2.2 baselines, rendered from the test scenes' 11 views
# (configs/data/bench_grasp_views.yaml): `--set grasp`.
GRASP_SCENES = REPO / "cache" / "datasets" / "bench_grasp_views" / "grasp"
SCENE_SETS = {
    "test": (TEST_SCENES, "test", "python -m data generate --config configs/data/bench.yaml --out cache/datasets/bench"),
    "grasp": (GRASP_SCENES, "grasp", "python -m data generate --config configs/data/bench.yaml --config "
              "configs/data/bench_grasp_views.yaml --sets grasp --out cache/datasets/bench_grasp_views"),
}
DEFAULT_BUNDLE = REPO / "outputs" / "posenet" / "tiny" / "model.pt"
SHIPPED_BUNDLE = REPO / "models" / "ffb6d_8obb_tabletop.pt"
VARIANTS = {
    "ffb6d": ("FFB6D-8OBB twin (thesis pipeline: matching + table support)",
              ["--no-refine", "--no-recover", "--no-fit", "--no-cover"], True),
    "ffb6d+refine": ("FFB6D-8OBB twin + physical refinement (no recovery, no cover)",
                     ["--no-recover", "--no-fit", "--no-cover"], True),
    "ffb6d+refine+recover": ("FFB6D-8OBB twin + refinement + recovery of missed objects, duplicates removed "
                             "(no cover)", ["--no-fit", "--no-cover"], True),
    # recon's defaults: recovery and cover on, the fit to the observation off (recon/fit.py:
    # not better on SimKinect depth)
    "ffb6d+refine+recover+cover": ("FFB6D-8OBB twin + refinement + recovery + each object grown, moved and (mugs) "
                                   "turned to cover its observed points (this work)", [], True),
    "ffb6d-all+refine": ("FFB6D-8OBB, all 11 views fused, + refinement (no recovery, no cover)",
                         ["--views", "all", "--no-recover", "--no-fit", "--no-cover"], True),
    "ffb6d-all+refine+recover+cover": ("FFB6D-8OBB, all 11 views fused, + refinement + recovery + cover",
                                       ["--views", "all"], True),
    "planes": ("plane-based baseline twin (3.2.1, GT segmentation)", ["--oracle", "--method", "planes", "--no-refine"],
               False),
    # The same baseline on the network's segmentation (its classes and dense instance points;
    # not its poses), so both twin methods are compared on the same input.
    "planes-ffb6d": ("plane-based baseline twin (3.2.1) on FFB6D-8OBB's segmentation",
                     ["--method", "planes", "--no-refine"], True),
}
THESIS = {name: "-" for name in VARIANTS} | {"ffb6d": "46.36 % (30 test scenes)", "planes": "65.01 % (50 scenes)"}


def reconstruct(variant: str, frames: Path, bundle: Path, out: Path) -> tuple[dict, float]:
    """Twins of the scenes linked under ``frames`` into ``out`` (skipped when already there);
    returns the recon CLI's summary and its seconds summed over the scenes."""
    summary = out / "summary.json"
    if summary.is_file():
        return _summary(summary)
    _, extra, needs_bundle = VARIANTS[variant]
    views = [] if "--views" in extra else ["--views", "top-down"]
    cmd = [sys.executable, "-m", "recon", "--frames", str(frames), "--out", str(out), *views,
           "--open-set", "--no-png", *extra]
    if needs_bundle:
        cmd += ["--checkpoint", str(bundle)]
    print("$ " + shlex.join(cmd), flush=True)
    subprocess.run(cmd, cwd=REPO, check=True)
    return _summary(summary)


def _summary(path: Path) -> tuple[dict, float]:
    """The recon CLI's summary, with the refinement's clearance its twins were built with
    (``refine_clearance_mm``), and its seconds summed over the scenes."""
    data = json.loads(path.read_text())
    refinement = data.get("config", {}).get("refinement", {})
    clearance = refinement.get("clearance_m") if data.get("config", {}).get("refine") else None
    # twins built before too_close_fraction existed pushed pairs closer than half the clearance
    too_close = None if clearance is None else clearance * refinement.get("too_close_fraction", 0.5)
    summary = {**data["summary"], "refine_clearance_mm": None if clearance is None else 1000 * clearance,
               "refine_too_close_mm": None if too_close is None else 1000 * too_close}
    return summary, sum(float(r.get("seconds", 0.0)) for r in data["scenes"])


@functools.cache
def database_resolver():
    """One :class:`grasp.benchmark.DatabaseResolver` for the run (it opens each database once)."""
    from grasp.benchmark import DatabaseResolver

    return DatabaseResolver()


@functools.cache
def true_crowding(scene_json: Path) -> int:
    """Objects of the true scene ``scene_json`` within 4 mm of a neighbour (the same for
    every variant: computed once per scene)."""
    from data.scene_spec import SceneSpec
    from recon.metrics import crowding

    gt = SceneSpec.load(scene_json)
    return crowding(gt, database_resolver()(gt))["close_objects"]


def twin_geometry(folders: list[Path], twins: Path) -> dict:
    """Medians of :func:`recon.metrics.placement_errors` over every paired object of the
    scenes' twins: centre error (mm), width and height ratios, per category, and the mug
    handle yaw error (median and share within 20 degrees); and counts over all twins: twin
    and true objects, twin objects astray (:func:`recon.metrics.astray_objects`, 4 cm) and
    objects within 4 mm of a neighbour (:func:`recon.metrics.crowding`), twin and true."""
    import numpy as np

    from data.scene_spec import SceneSpec
    from recon.metrics import astray_objects, crowding, placement_errors

    resolve = database_resolver()
    recs = []
    counts = {"twin_objects": 0, "true_objects": 0, "astray_objects": 0, "close_objects_4mm": 0,
              "true_close_objects_4mm": 0}
    for f in folders:
        path = twins / f"{f.name}.json"
        if path.is_file():
            gt, twin = SceneSpec.load(f / "scene.json"), SceneSpec.load(path)
            recs += placement_errors(gt, twin, resolve(gt))
            counts["twin_objects"] += len(twin.objects)
            counts["true_objects"] += len(gt.objects)
            counts["astray_objects"] += astray_objects(gt, twin)
            counts["close_objects_4mm"] += crowding(twin, resolve(twin))["close_objects"]
            counts["true_close_objects_4mm"] += true_crowding(f / "scene.json")

    def medians(rows: list[dict]) -> dict:
        return {"objects": len(rows), **{k: round(float(np.median([r[k] for r in rows])), 3) if rows else None
                                         for k in ("centre_error_mm", "width_ratio", "height_ratio")}}

    yaws = [r["handle_yaw_error_deg"] for r in recs if r["handle_yaw_error_deg"] is not None]
    return {**counts, "all": medians(recs),
            "per_category": {c: medians([r for r in recs if r["category"] == c]) for c in ("bottle", "bowl", "can", "mug")},
            "mug_handle_yaw_error_deg_median": round(float(np.median(yaws)), 1) if yaws else None,
            "mug_handle_within_20deg_percent": round(100 * float(np.mean(np.asarray(yaws) <= 20)), 1) if yaws else None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=10, help="first N scenes of the set")
    ap.add_argument("--set", choices=sorted(SCENE_SETS), default="test",
                    help="test: the held-out test scenes (unseen models); grasp: the 50 scenes of the grasp baselines")
    ap.add_argument("--bundle", type=Path, default=DEFAULT_BUNDLE, help="exported posenet bundle")
    ap.add_argument("--config", default=str(REPO / "configs" / "grasp" / "default.yaml"))
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated subset of {list(VARIANTS)}")
    ap.add_argument("--result", type=Path, default=RESULT, help="Markdown section to write")
    args = ap.parse_args(argv)

    from grasp.benchmark import run_benchmark
    from grasp.config import load_config

    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variants {unknown}; choose from {list(VARIANTS)}")
    if any(VARIANTS[v][2] for v in variants) and not args.bundle.is_file():
        raise SystemExit(f"no bundle {args.bundle}: run `python -m benchmarks.train_tiny` first (or pass --bundle)")
    scene_dir, prefix, make_them = SCENE_SETS[args.set]
    folders = sorted(p for p in scene_dir.glob(f"{prefix}_*") if (p / "scene.json").is_file())[: args.scenes]
    if not folders:
        raise SystemExit(f"no {args.set} scenes under {scene_dir}: {make_them}")
    if args.set == "grasp" and not list(folders[0].glob("*_meta.json")):
        raise SystemExit(f"{folders[0]} holds a scene spec but no rendered views: {make_them}")
    root = REPO / "cache" / "twin_grasp" / (f"first{len(folders)}" if args.set == "test" else f"grasp{len(folders)}")
    frames = root / "frames"  # the chosen scene folders, linked, so the recon CLI sees only them
    frames.mkdir(parents=True, exist_ok=True)
    for f in folders:
        link = frames / f.name
        if not link.exists():
            link.symlink_to(f)
    # The recon CLI finds the object database through the dataset.json above the frames.
    meta = frames / "dataset.json"
    if not meta.exists():
        meta.symlink_to(scene_dir.parent / "dataset.json")
    config = load_config(args.config)
    # A network's twins are cached under its file's name and content: a bundle retrained in
    # place, or another `model.pt`, gets twins of its own.
    bundle_key = f"{args.bundle.stem}-{hashlib.sha1(args.bundle.read_bytes()).hexdigest()[:8]}" \
        if any(VARIANTS[v][2] for v in variants) else None
    rows = []
    load0 = os.getloadavg()[0]
    for v in variants:
        # Twins and attempts of a network variant belong to its bundle: another bundle starts afresh.
        work = root / (f"{v}@{bundle_key}" if VARIANTS[v][2] else v)
        recon, t_recon = reconstruct(v, frames, args.bundle.resolve(), work / "twins")
        summary = run_benchmark([f / "scene.json" for f in folders], "recon", config, work / "grasp",
                                twins=work / "twins", progress=True)
        rows.append((v, {**recon, "geometry": twin_geometry(folders, work / "twins")}, summary, t_recon))
    load1 = os.getloadavg()[0]

    resolved = args.bundle.resolve()
    bundle = resolved.relative_to(REPO) if resolved.is_relative_to(REPO) else args.bundle
    # Sections of the shipped network keep the plain title; another network's names it.
    other = "" if resolved == SHIPPED_BUNDLE else f", network `{bundle}`"
    # A variant run on its own (to replace its row in a fuller section) names itself.
    alone = f", {variants[0]} only" if len(variants) == 1 else ""
    lines = [
        f"## Grasping through reconstructed twins, {len(folders)} {args.set} scenes, trajectory transfer{other}{alone} "
        f"(`python -m benchmarks.bench_twin_grasp --scenes {len(folders)}"
        f"{'' if args.set == 'test' else ' --set ' + args.set}{f' --bundle {bundle}' if other else ''}"
        f"{f' --variants {variants[0]}' if alone else ''}`)",
        "",
        f"Machine: {cpu_model()}, {os.cpu_count()} cores; load average {load0:.2f} / {load1:.2f} before / after. "
        + (f"Scenes: the first {len(folders)} test scenes of `cache/datasets/bench` (test-split models, unseen by the "
           "network)" if args.set == "test" else
           f"Scenes: the first {len(folders)} grasp scenes of the Table 2.2 baselines, rendered from 11 views "
           "(`cache/datasets/bench_grasp_views`; models of both splits: the network was trained on scenes of the "
           "train-split ones, and matching knows only those)")
        + ", top-down view unless the row says otherwise, SimKinect depth, open-set matching (train-split models only); grasp config "
        f"`{Path(args.config).relative_to(REPO) if Path(args.config).is_relative_to(REPO) else args.config}`. "
        + (f"Network: `{bundle}` (cache key `{bundle_key}`: its name and the first 8 hex digits of its SHA-1). "
           if bundle_key else "")
        + "Every object is the target once; plan and execute in the twin, then replay the joint trajectory in "
        "the original scene; success is judged there.",
        "",
        "| twin | objects kept apart (mm; pairs closer than pushed) | unstable twins | scene CD mean (mm) | attempts | success "
        "| per category (bottle / bowl / can / mug) | thesis | s per attempt |",
        "|---|---:|---:|---:|---:|---:|---|---|---:|",
    ]
    for v, recon, s, _ in rows:
        cats = " / ".join(f"{100 * s.per_category[c]['rate']:.0f}%" if c in s.per_category else "-"
                          for c in ("bottle", "bowl", "can", "mug"))
        cd = recon.get("scene_chamfer_mm_mean")
        gap, near = recon.get("refine_clearance_mm"), recon.get("refine_too_close_mm")
        lines.append(f"| {VARIANTS[v][0]} | {'-' if gap is None else f'{gap:g} ({near:g})'} | "
                     f"{recon.get('unstable_scenes')} / {recon.get('simulated_scenes')} | "
                     f"{'-' if cd is None else f'{cd:.2f}'} | {s.n_attempts} | **{100 * s.success_rate:.1f}%** | {cats} | "
                     f"{THESIS[v]} | {s.mean_s:.2f} |")
    lines += ["", "Failure reasons:", "", "| twin | " + " | ".join(["reason", "attempts"]) + " |", "|---|---|---:|"]
    for v, _, s, _ in rows:
        for r, n in s.reasons.items():
            lines.append(f"| {v} | {r} | {n} |")
    lines += ["", "Twin geometry against the original scenes (objects paired by centre; medians): centre error "
              "in the table plane, largest horizontal extent and height of the twin's box over the original's, "
              "and the angle between a mug's handle axis in the twin and in the scene:", "",
              "| twin | objects paired | twin / true objects | astray (> 4 cm) | within 4 mm of a neighbour (twin / true) "
              "| centre error (mm) | width ratio | height ratio | width ratio bottle / bowl / can / mug "
              "| mug handle yaw error (median, within 20°) |", "|---|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    for v, recon, _, _ in rows:
        g = recon["geometry"]
        per = " / ".join("-" if g["per_category"][c]["width_ratio"] is None else f"{g['per_category'][c]['width_ratio']:.2f}"
                         for c in ("bottle", "bowl", "can", "mug"))
        yaw = ("-" if g["mug_handle_yaw_error_deg_median"] is None else
               f"{g['mug_handle_yaw_error_deg_median']:.0f}°, {g['mug_handle_within_20deg_percent']:.0f}%")
        a = g["all"]
        counts = (f"{g['twin_objects']} / {g['true_objects']} | {g['astray_objects']} | "
                  f"{g['close_objects_4mm']} / {g['true_close_objects_4mm']}")
        lines.append(f"| {v} | {a['objects']} | {counts} | {a['centre_error_mm']:.1f} | {a['width_ratio']:.2f} | "
                     f"{a['height_ratio']:.2f} | {per} | {yaw} |" if a["objects"]
                     else f"| {v} | 0 | {counts} | - | - | - | - | - |")
    lines += [
        "",
        "Reconstruction seconds (all scenes, including the metrics and their stability simulation): "
        + ", ".join(f"{v} {t:.0f} s" for v, _, _, t in rows) + ".",
        "",
        "Setup differences: the thesis's twins came from the full FFB6D-8OBB trained on its SAPIEN "
        "dataset (ShapeNet models, 30 test scenes) and the plane baseline was run on its 50 grasp scenes; "
        f"ours use the network `{args.bundle.name}` (see its section in this file) and procedural models. "
        "Without the refinement, twins built from tilted pose estimates topple in the twin itself, which "
        "fails the attempt there (counted as collision_on_approach: a neighbour falls). The oracle twin "
        "(`benchmarks/results/grasp_oracle_contact_patch.md`) is the upper bound of the approach.",
        "",
    ]
    text = "\n".join(lines)
    write_section(args.result, text, figures(rows, len(folders), args.bundle.name, cpu_model(), (load0, load1),
                                             args.set))
    print(text)
    return 0


def figures(rows: list, n_scenes: int, bundle: str, machine: str, load: tuple[float, float],
            scene_set: str = "test") -> dict:
    """The table as ``{"rows": [{"twin", "network", "scenes", "views", "attempts",
    "success_rate" (percent), "failures", "per_category" (percent), "scene_cd_mean_mm",
    "scene_cd_median_mm", "unstable", "seconds_per_attempt"}]}``."""
    out = []
    for v, recon, s, t_recon in rows:
        args = VARIANTS[v][1]
        out.append({
            "twin": v, "label": VARIANTS[v][0], "network": bundle if VARIANTS[v][2] else None,
            "segmentation": "network" if VARIANTS[v][2] else "ground truth",
            "scenes": n_scenes, "scene_set": scene_set, "views": "all" if "all" in args else "top-down", "depth": "SimKinect",
            "attempts": s.n_attempts, "successes": s.n_success, "success_rate": round(100 * s.success_rate, 2),
            "failures": dict(s.reasons),
            "per_category": {c: round(100 * d["rate"], 2) for c, d in s.per_category.items()},
            "scene_cd_mean_mm": recon.get("scene_chamfer_mm_mean"),
            "scene_cd_median_mm": recon.get("scene_chamfer_mm_median"),
            "unstable": recon.get("unstable_scenes"), "seconds_per_attempt": round(s.mean_s, 3),
            "refine_clearance_mm": recon.get("refine_clearance_mm"),
            "refine_too_close_mm": recon.get("refine_too_close_mm"),
            "twin_geometry": recon.get("geometry"),
            "reconstruction_s": round(t_recon, 1), "thesis": THESIS[v],
        })
    return {"rows": out, "machine": machine, "load_average_before_after": [round(x, 2) for x in load]}


if __name__ == "__main__":
    sys.exit(main())
