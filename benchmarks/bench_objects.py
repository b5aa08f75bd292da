"""Object-database build speed: the full procedural database (530 models) and a demo subset.

Run ``python -m benchmarks.bench_objects``; prints a Markdown section and writes it to
``benchmarks/results/objects.md``. Builds, from scratch into a temporary folder:

* the demo database (thesis counts x 0.1, 53 models) with 1 process, timing every model,
  which gives the per-category cost;
* the full thesis database (530 models) with ``--workers`` processes (default 2).

Reports wall and CPU seconds (the machine may be shared), models/s, collision parts per
model, the size on disk, and how closely the collision parts match the visual meshes. ``--skip-full`` leaves out the full build (about a minute on
two cores).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from benchmarks.harness import cpu_model, write_section
from data.objects.database import THESIS_COUNTS, ObjectDatabase, _build_one, plan_procedural, scale_counts

RESULTS = Path(__file__).resolve().parent / "results" / "objects.md"


def cpu_seconds() -> float:
    """CPU time of this process and its finished children (user + system)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def folder_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def per_model_times(root: Path, seed: int, counts) -> dict[str, list[float]]:
    """Build every model of ``counts`` in one process, timing each; then write the index."""
    times: dict[str, list[float]] = defaultdict(list)
    for item in plan_procedural(seed, counts):
        t = time.perf_counter()
        _build_one((str(root), seed, item))
        times[item["category"]].append(time.perf_counter() - t)
    ObjectDatabase.build_procedural(root, seed=seed, counts=counts, progress=False)  # all kept: writes the index
    return times


def timed_build(root: Path, seed: int, counts, workers: int) -> tuple[ObjectDatabase, float, float]:
    c0, t0 = cpu_seconds(), time.perf_counter()
    db = ObjectDatabase.build_procedural(root, seed=seed, counts=counts, progress=False, workers=workers)
    return db, time.perf_counter() - t0, cpu_seconds() - c0


def parts_table(db: ObjectDatabase) -> list[str]:
    rows = ["| category | models | collision parts (mean / max) | visual triangles (mean) | mass g (min-max) |",
            "|---|---:|---:|---:|---:|"]
    for cat in THESIS_COUNTS:
        ms = db.models(cat)
        if not ms:
            continue
        parts = [len(m.collision_parts) for m in ms]
        tris = [sum(1 for line in m.visual_file.read_text().splitlines() if line.startswith("f ")) for m in ms[:10]]
        mass = [m.mass * 1000 for m in ms]
        rows.append(f"| {cat} | {len(ms)} | {statistics.mean(parts):.1f} / {max(parts)} | {statistics.mean(tris):,.0f} | "
                    f"{min(mass):.0f}-{max(mass):.0f} |")
    return rows


def collision_fidelity(db: ObjectDatabase, per_category: int = 6, seed: int = 0) -> list[str]:
    """How closely the convex parts match the visual mesh (Monte Carlo in the model's box).

    * coverage: largest distance from 1000 visual-surface samples to the union of the hulls;
    * added / lost: volume inside the hulls but outside the mesh (and the reverse) divided by
      the mesh's surface area, i.e. a mean thickness the physics shape gains / loses.
    """
    import open3d as o3d
    import trimesh
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(seed)
    rows = ["| category | models checked | coverage max (mm) | added, mean (mm) | added, max (mm) | lost, max (mm) |",
            "|---|---:|---:|---:|---:|---:|"]
    for cat in THESIS_COUNTS:
        ms = db.models(cat)[:: max(1, len(db.models(cat)) // per_category)][:per_category]
        cov, add, lost = [], [], []
        for m in ms:
            mesh, hulls = m.visual_mesh(), m.collision_meshes()
            eqs = [ConvexHull(h.vertices).equations for h in hulls]

            def inside(p, eqs=eqs):
                return np.any([np.all(p @ e[:, :3].T + e[:, 3] <= 1e-9, axis=1) for e in eqs], axis=0)

            pts, _ = m.surface_points()
            pts = pts[:1000]
            out = ~inside(pts)
            d = 0.0
            if out.any():
                hm = trimesh.util.concatenate(hulls)
                sc = o3d.t.geometry.RaycastingScene()
                sc.add_triangles(o3d.core.Tensor(hm.vertices.astype(np.float32)), o3d.core.Tensor(hm.faces.astype(np.uint32)))
                d = float(sc.compute_distance(o3d.core.Tensor(pts[out].astype(np.float32))).numpy().max())
            cov.append(d)
            box = rng.uniform(-m.extents / 2, m.extents / 2, size=(20000, 3))
            sc = o3d.t.geometry.RaycastingScene()
            sc.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
            iv = sc.compute_occupancy(o3d.core.Tensor(box.astype(np.float32))).numpy().astype(bool)
            ih = inside(box)
            vol = float(np.prod(m.extents))
            add.append((ih & ~iv).mean() * vol / mesh.area)
            lost.append((iv & ~ih).mean() * vol / mesh.area)
        rows.append(f"| {cat} | {len(ms)} | {1000 * max(cov):.2f} | {1000 * statistics.mean(add):.2f} | "
                    f"{1000 * max(add):.2f} | {1000 * max(lost):.2f} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2, help="processes for the full build (default 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-full", action="store_true", help="only the demo database")
    ap.add_argument("--no-write", action="store_true", help=f"do not write {RESULTS}")
    args = ap.parse_args(argv)

    load0 = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="bench_objects_"))
    try:
        demo_counts = scale_counts(THESIS_COUNTS, 0.1)
        n_demo = sum(a + b for a, b in demo_counts.values())
        c0, t0 = cpu_seconds(), time.perf_counter()
        times = per_model_times(tmp / "demo", args.seed, demo_counts)
        demo_wall, demo_cpu = time.perf_counter() - t0, cpu_seconds() - c0
        demo_db = ObjectDatabase.open(tmp / "demo")
        full = None
        if not args.skip_full:
            full = timed_build(tmp / "full", args.seed, THESIS_COUNTS, args.workers)
        load1 = os.getloadavg()[0]

        import torch

        lines = [
            "## Object database build (`python -m benchmarks.bench_objects`)",
            "",
            f"Machine: {cpu_model()}, {os.cpu_count()} cores visible; Python {platform.python_version()}, "
            f"numpy {np.__version__}, torch {torch.__version__}. Load average before/after: {load0:.2f} / {load1:.2f} "
            "(shared machine: CPU seconds are the steadier figure). Procedural generators, seed "
            f"{args.seed}; every build starts from an empty folder and includes the 4096 surface samples per model.",
            "",
            "| build | models | processes | seconds (wall) | seconds (CPU) | models/s (wall) | size on disk |",
            "|---|---:|---:|---:|---:|---:|---:|",
            f"| demo (thesis counts x 0.1) | {n_demo} | 1 | {demo_wall:.1f} | {demo_cpu:.1f} | {n_demo / demo_wall:.2f} | "
            f"{folder_bytes(tmp / 'demo') / 2**20:.0f} MiB |",
        ]
        if full is not None:
            db, wall, cpu = full
            lines.append(f"| full (thesis counts, Figure 3.9a) | {len(db)} | {args.workers} | {wall:.1f} | {cpu:.1f} | "
                         f"{len(db) / wall:.2f} | {folder_bytes(db.root) / 2**20:.0f} MiB |")
        lines += ["", "Per model, one process (demo build):", "",
                  "| category | models | ms per model (median) | ms (max) |", "|---|---:|---:|---:|"]
        for cat, ts in times.items():
            lines.append(f"| {cat} | {len(ts)} | {1000 * statistics.median(ts):.0f} | {1000 * max(ts):.0f} |")
        lines += ["", "Models of the " + ("full" if full is not None else "demo") + " database:", ""]
        lines += parts_table(full[0] if full is not None else demo_db)
        lines += ["", "Collision parts against the visual mesh (analytic decomposition; see "
                  "`collision_fidelity` for the definitions):", ""]
        lines += collision_fidelity(full[0] if full is not None else demo_db)
        text = "\n".join(lines) + "\n"
        print(text)
        if not args.no_write:
            write_section(RESULTS, text)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
