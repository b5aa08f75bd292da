"""Scene reconstruction on the benchmark test scenes: geometry, stability and speed.

Run ``python -m benchmarks.bench_recon`` (after the lead's ``cache/datasets/bench`` exists);
prints a Markdown section and writes it to ``benchmarks/results/recon.md``.

Setup (the thesis's section 3.3.6 protocol): the 30 test scenes, the top-down view only,
oracle poses from the frame labels perturbed by 5 deg / 1 cm / 5 % (seed 0), SimKinect
depth for the observed points and the table plane, open set (train-split models only).
Rows: the thesis's pipeline (CAD matching with 3-DoF rescaling + table support), the same
with the physical refinement, and the plane-based baseline (thesis 3.2.1), without and
with the refinement. The scene Chamfer distance is the mean of the two directed mean
nearest-neighbour distances between the objects' surfaces, not squared, in millimetres;
a scene is unstable when any object tilts 18 deg or more within 2 s of SAPIEN simulation.

``--study`` adds the choice of the matching distance (visible / one-way / two-way), the
exact-pose, point-to-point and all-views rows; ``--scenes N`` uses the first N scenes. The default run reconstructs the
30 scenes twice (matching and baseline) and times the matcher: about 4 minutes on a
shared 2-core machine (``--study``: about 11).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import statistics
import sys
import time
from pathlib import Path

from benchmarks.harness import cpu_model, write_section

RESULTS = Path(__file__).resolve().parent / "results" / "recon.md"
DEFAULT_DATASET = Path("cache/datasets/bench")


def _open_db(dataset: Path, explicit: str | None):
    from recon.__main__ import find_database

    return find_database(dataset, explicit)


# --------------------------------------------------------------------------- matching speed


def match_timing(db, folder: Path, repeats: int) -> list[tuple]:
    """(label, models, cold seconds, warm median wall and CPU seconds with the cascade,
    warm median wall seconds without)."""
    from recon.matching import MatchingConfig, ModelMatcher, clear_model_cache
    from recon.oracle import OracleConfig, oracle_detections
    from recon.reconstruct import load_scene_frames

    frame = load_scene_frames(folder, "top-down")[0]
    dets = oracle_detections(frame, "noisy", OracleConfig())
    rows = []
    for category, model_set in (("mug", "closed"), ("mug", "open"), ("bowl", "closed")):
        cls = {"mug": 6, "bowl": 2}[category]
        det = next((d for d in dets if d.class_id == cls), None)
        if det is None:
            continue
        clear_model_cache()
        out = []
        for shortlist in (MatchingConfig().shortlist, 0):
            matcher = ModelMatcher(db, model_set, MatchingConfig(shortlist=shortlist))
            t0 = time.perf_counter()
            first = matcher.match(det, frame.camera_pose)
            cold = time.perf_counter() - t0
            times, cpu = [], []
            for _ in range(repeats):
                t0, c0 = time.perf_counter(), time.process_time()
                m = matcher.match(det, frame.camera_pose)
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
            assert m.model.model_id == first.model.model_id
            out.append((cold, statistics.median(times), statistics.median(cpu)))
        n = len(matcher.bank(category).models)
        rows.append((f"{category}, {model_set} set", n, out[0][0], out[0][1], out[0][2], out[1][1]))
    return rows


# --------------------------------------------------------------------------- scene runs


@dataclasses.dataclass
class Row:
    """One method's figures over the scenes."""

    name: str
    scene_cd_mm: list[float] = dataclasses.field(default_factory=list)
    object_cd_mm: list[float] = dataclasses.field(default_factory=list)
    unstable: list[bool] = dataclasses.field(default_factory=list)
    drifted: list[bool] = dataclasses.field(default_factory=list)
    seconds: list[float] = dataclasses.field(default_factory=list)
    objects_missing: int = 0

    def line(self, n_scenes: int) -> str:
        cd = self.scene_cd_mm
        return (f"| {self.name} | {statistics.fmean(cd):.2f} | {statistics.median(cd):.2f} | "
                f"{statistics.fmean(self.object_cd_mm):.2f} | {sum(self.unstable)} / {n_scenes} | "
                f"{sum(self.drifted)} | {statistics.fmean(self.seconds):.2f} |")


def _score(row: Row, gt, twin, db, seconds: float, stab: dict | None) -> None:
    from recon.metrics import per_object_chamfer, scene_chamfer, stability

    row.scene_cd_mm.append(scene_chamfer(gt, twin, db).mm)
    per = per_object_chamfer(gt, twin, db)
    row.object_cd_mm += [p["chamfer_mm"] for p in per if p["chamfer_mm"] is not None]
    row.objects_missing += sum(p["chamfer_mm"] is None for p in per)
    if stab is None:
        stab = stability(twin, db).to_json()
    row.unstable.append(bool(stab["unstable"]))
    row.drifted.append(stab["max_drift_m"] > 0.01)
    row.seconds.append(seconds)


def run_scenes(folders: list[Path], db, cfg, name: str, refined_name: str | None, changes: list | None = None
               ) -> list[Row]:
    """Reconstruct every scene with ``cfg``; rows for the unrefined twin and, when
    ``refined_name`` is given, the refined one (the same matching, then the refinement)."""
    from recon.reconstruct import load_ground_truth, reconstruct_scene
    from recon.refine import refine_scene

    base, refined = Row(name), Row(refined_name or "")
    print(f"[bench_recon] {name}: {len(folders)} scenes", file=sys.stderr, flush=True)
    for folder in folders:
        gt = load_ground_truth(folder)
        t0 = time.perf_counter()
        res = reconstruct_scene(folder, db, dataclasses.replace(cfg, refine=False))
        t_match = time.perf_counter() - t0
        _score(base, gt, res.unrefined, db, t_match, None)
        if refined_name:
            t0 = time.perf_counter()
            scores = {m.placed.instance_id: float(m.detection.score) for m in res.matches} or None
            twin, rep = refine_scene(res.unrefined, db, cfg.refinement, scores)
            _score(refined, gt, twin, db, t_match + time.perf_counter() - t0, rep.stability)
            if changes is not None:
                changes.append(rep)
    return [base, refined] if refined_name else [base]


def warm_up(db, cfg) -> float:
    """Load what every scene shares once (the models' stacked surface samples for matching,
    the baseline's model planes), so that the per-scene seconds are those of a warm process."""
    from recon.baselines.planes import model_planes
    from recon.matching import ModelMatcher

    t0 = time.perf_counter()
    matcher = ModelMatcher(db, cfg.model_set, cfg.matching)
    for category in ("bottle", "bowl", "can", "mug"):
        for m in matcher.bank(category).models:
            model_planes(m, cfg.planes)
    return time.perf_counter() - t0


def change_summary(reports: list) -> list[str]:
    objs = [o for r in reports for o in r.objects]
    moved = [o.in_plane_m for o in objs if o.in_plane_m > 1e-6]
    shrunk = [o.scale_factor for o in objs if o.scale_factor < 1.0]
    tilts = [o.tilt_correction_deg for o in objs]
    pens = [p["depth_mm"] for r in reports for p in r.initial_penetrations]
    return [
        f"- penetrating pairs before refinement: {len(pens)} in {sum(bool(r.initial_penetrations) for r in reports)} "
        f"scenes (depth mean {statistics.fmean(pens) if pens else 0:.1f} mm, max {max(pens, default=0):.1f} mm); "
        f"after: {sum(len(r.remaining_penetrations) for r in reports)}",
        f"- objects moved in the table plane: {len(moved)} of {len(objs)} (mean {1000 * statistics.fmean(moved) if moved else 0:.1f} mm, "
        f"max {1000 * max(moved, default=0):.1f} mm); shrunk: {len(shrunk)} (smallest factor {min(shrunk, default=1):.2f}); "
        f"dropped: {sum(o.dropped for o in objs)}",
        f"- tilt corrected to upright: mean {statistics.fmean(tilts):.1f} deg, max {max(tilts):.1f} deg; "
        f"refinement time {statistics.fmean(r.seconds for r in reports):.2f} s per scene (including its SAPIEN check, "
        "2 s of simulated time)",
    ]


def run(dataset: Path, db_path: str | None, n_scenes: int, study: bool, repeats: int) -> str:
    import torch

    from recon.oracle import OracleConfig
    from recon.reconstruct import ReconConfig, scene_folders

    folders = scene_folders(dataset / "test")[:n_scenes]
    if not folders:
        raise SystemExit(f"no test scenes under {dataset / 'test'}")
    db = _open_db(dataset, db_path)
    load_before = os.getloadavg()
    t_all = time.perf_counter()
    timing = match_timing(db, folders[0], repeats)
    cfg = ReconConfig()  # oracle, top-down, noisy depth, open set, 5 deg / 1 cm / 5 %, visible distance
    t_warm = warm_up(db, cfg)
    reports: list = []
    rows = run_scenes(folders, db, cfg, "thesis pipeline: CAD matching (3-DoF) + table support",
                      "+ physical refinement (this work)", reports)
    rows += run_scenes(folders, db, dataclasses.replace(cfg, method="planes"), "plane-based baseline (HZJ+21, 3.2.1)",
                       "plane-based baseline + physical refinement")
    study_rows: list[Row] = []
    if study:
        for dist in ("one-way", "two-way"):
            c = dataclasses.replace(cfg, matching=dataclasses.replace(cfg.matching, distance=dist))
            study_rows += run_scenes(folders, db, c, f"{dist}, no refinement", f"{dist}, refined")
        study_rows += run_scenes(folders, db, dataclasses.replace(cfg, oracle=OracleConfig(noise=None)),
                                 "exact poses (open set), no refinement", "exact poses (open set), refined")
        study_rows += run_scenes(folders, db, dataclasses.replace(cfg, oracle=OracleConfig(noise=None), model_set="closed"),
                                 "exact poses, closed set, no refinement", None)
        study_rows += run_scenes(folders, db, dataclasses.replace(cfg, matching=dataclasses.replace(
            cfg.matching, point_to_plane=False)), "visible, point-to-point, no refinement", None)
        study_rows += run_scenes(folders, db, dataclasses.replace(cfg, views="all"),
                                 "all views fused (independent noise per view), no refinement",
                                 "all views fused, refined")
    total = time.perf_counter() - t_all
    load_after = os.getloadavg()
    n = len(folders)
    counts = {c: len(db.models(c, split="train")) for c in ("bottle", "bowl", "can", "mug")}
    header = ("| method | scene CD mean (mm) | scene CD median (mm) | per-object CD mean (mm) | unstable scenes | "
              "scenes with drift > 1 cm | seconds per scene |")
    lines = [
        "## Scene reconstruction (`python -m benchmarks.bench_recon`)",
        "",
        f"Machine: {cpu_model()}, {os.cpu_count()} cores, shared with other jobs (load average "
        f"{load_before[0]:.1f} before, {load_after[0]:.1f} after); Python {platform.python_version()}, "
        f"torch {torch.__version__} (matching on {ReconConfig().matching.threads} thread). Whole run: {total / 60:.1f} min.",
        "",
        f"Data: the first {n} test scenes of `{dataset}` (their models are test-split models), top-down view, "
        "SimKinect depth. Detections: oracle poses from the frame labels with noise 5 deg RMS rotation, 1 cm RMS "
        "translation, 5 % per-axis size (seed 0). Open set: matching uses only the train-split models "
        f"({', '.join(f'{v} {k}s' for k, v in counts.items())}). CD: mean of the two directed mean "
        "nearest-neighbour distances between the surfaces of all objects (about 4 samples per cm^2), not squared, "
        "mm. Unstable: some object tilts >= 18 deg within 2 s of SAPIEN simulation (thesis 3.3.1); drift is "
        "reported beside it. Seconds per scene: the reconstruction alone (not the evaluation), in a warm "
        f"process (loading the models' samples and the baseline's model planes once took {t_warm:.0f} s).",
        "",
        header,
        "|---|---:|---:|---:|---:|---:|---:|",
        *[r.line(n) for r in rows],
        "",
        "What the refinement changed (matching rows):",
        "",
        *change_summary(reports),
        "",
        "The thesis reports 4 of 30 unstable reconstructions for its pipeline on predicted poses (FFB6D-8OBB) and "
        "3 of 50 for the plane-based baseline on its own reconstructions; the rows above use oracle poses with "
        "noise instead, so only the comparison between rows is like for like.",
        "",
        "Matching speed: one detection (a mug or bowl of the first scene) against every model of its class "
        "(torch, one thread, this CPU; median of the warm calls); cold = first call, including loading the "
        "models' surface samples:",
        "",
        "| detection vs models | models | cold (s) | coarse-to-fine, wall (s) | coarse-to-fine, CPU (s) | "
        "all at full density, wall (s) |",
        "|---|---:|---:|---:|---:|---:|",
        *[f"| {label} | {m} | {c:.2f} | {w:.3f} | {u:.3f} | {f:.3f} |" for label, m, c, w, u, f in timing],
        "",
        "Coarse-to-fine: every model is scored with 256 observed points against 512 of its samples, the 16 best "
        "again with 512 against 2048 (the 'full density' column scores every model that way). Target: <= 1 s "
        "for one object against the 210 mugs. Wall time on this shared machine includes waiting for the CPU; "
        "CPU time is the steadier figure.",
        "",
    ]
    if study_rows:
        lines += [
            "Choice of the matching distance and other ablations (same scenes and noise):",
            "",
            header,
            "|---|---:|---:|---:|---:|---:|---:|",
            dataclasses.replace(rows[0], name="visible (default), no refinement").line(n),
            dataclasses.replace(rows[1], name="visible (default), refined").line(n),
            *[r.line(n) for r in study_rows],
            "",
        ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", type=Path, default=DEFAULT_DATASET, help="generated dataset root")
    parser.add_argument("--db", default=None, help="object database (default: the dataset's)")
    parser.add_argument("--scenes", type=int, default=30, help="number of test scenes")
    parser.add_argument("--study", action="store_true", help="also compare the matching distances and ablations")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per matching figure (median)")
    parser.add_argument("--no-write", action="store_true", help=f"do not write {RESULTS}")
    args = parser.parse_args(argv)
    text = run(args.dataset, args.db, args.scenes, args.study, args.repeats)
    print(text)
    if not args.no_write:
        write_section(RESULTS, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
