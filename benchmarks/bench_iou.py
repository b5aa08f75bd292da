"""3D IoU and pose-mAP speed on one CPU core.

Run ``python -m benchmarks.bench_iou``; prints a Markdown section and writes it to
``benchmarks/results/iou.md``. Measures the exact IoU (batched, vectorised clipping) on
overlapping pairs and on a mix with disjoint pairs, the symmetric variant (20 rotations
per pair), the NOCS-compatible and AABB modes, and the full NOCS-protocol evaluation
(IoU and pose AP over the 101 x 62 x 22 threshold grids) of 1000 synthetic frames.
About a minute by default.
"""

from __future__ import annotations

import os

from benchmarks.harness import cpu_model, pin_threads, write_section

pin_threads(force=True)  # one thread each, whatever the caller set: before numpy / torch create their pools

import argparse  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from data.conventions import make_sRT  # noqa: E402
from posenet.metrics import FrameResult, compute_pose_map_modes, iou_3d_batch  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "iou.md"


def random_boxes(n: int, rng: np.random.Generator, spread: float) -> tuple[np.ndarray, np.ndarray]:
    """n boxes (sRT, scales): random orientation, 5-30 cm diagonal, centres within +-spread m."""
    R = Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix()
    s = rng.uniform(0.05, 0.3, n)
    sc = rng.uniform(0.2, 1.0, (n, 3))
    sc /= np.linalg.norm(sc, axis=1, keepdims=True)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = s[:, None, None] * R
    T[:, :3, 3] = rng.uniform(-spread, spread, (n, 3)) + [0.0, 0.0, 0.8]
    return T, sc


def synthetic_frames(n: int, rng: np.random.Generator) -> list[FrameResult]:
    """Tabletop-like frames: 3-7 objects of bottle/bowl/can/mug, noisy detections, misses,
    false positives."""
    frames = []
    for _ in range(n):
        m = int(rng.integers(3, 8))
        cls = rng.choice([1, 2, 4, 6], m)
        R = Rotation.random(m, random_state=int(rng.integers(1 << 30))).as_matrix()
        t = np.c_[rng.uniform(-0.3, 0.3, m), rng.uniform(-0.2, 0.2, m), rng.uniform(0.6, 1.1, m)]
        s = rng.uniform(0.08, 0.25, m)
        sc = rng.uniform(0.3, 1.0, (m, 3))
        sc /= np.linalg.norm(sc, axis=1, keepdims=True)
        gt = np.array([make_sRT(R[i], t[i], s[i]) for i in range(m)])
        keep = rng.random(m) > 0.1
        noise = Rotation.from_rotvec(rng.normal(0, math.radians(5), (m, 3))).as_matrix()
        pred = np.array(
            [make_sRT(noise[i] @ R[i], t[i] + rng.normal(0, 0.015, 3), s[i] * rng.uniform(0.9, 1.1)) for i in range(m)]
        )[keep]
        fp, fp_sc = random_boxes(int(rng.integers(0, 3)), rng, 0.3)
        frames.append(
            FrameResult(
                gt_class_ids=cls,
                gt_RTs=gt,
                gt_scales=sc,
                gt_handle_visibility=rng.integers(0, 2, m),
                pred_class_ids=np.r_[cls[keep], rng.choice([1, 2, 4, 6], len(fp))],
                pred_scores=rng.uniform(0, 1, len(pred) + len(fp)),
                pred_RTs=np.concatenate([pred.reshape(-1, 4, 4), fp]),
                pred_scales=np.concatenate([sc[keep], fp_sc]),
            )
        )
    return frames


def measure(fn: Callable[[], object], repeats: int, warmup: bool = True) -> tuple[float, float]:
    """(median wall seconds, median CPU seconds of this thread) over ``repeats`` calls."""
    if warmup:
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.thread_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def run(pairs: int, frames: int, repeats: int) -> str:
    import torch

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    load_before = os.getloadavg()
    A, sa = random_boxes(pairs, rng, 0.05)
    B, sb = random_boxes(pairs, rng, 0.05)
    C, sc = random_boxes(pairs, rng, 0.25)  # mostly far from A: the AABB pre-test rejects them
    overlap_frac = float(np.mean(iou_3d_batch(A, sa, B, sb, mode="exact") > 0))
    mixed_frac = float(np.mean(iou_3d_batch(A, sa, C, sc, mode="exact") > 0))
    n_sym = max(pairs // 10, 1)

    rows = []

    def add(label: str, n: int, fn: Callable[[], object], reps: int = repeats) -> None:
        wall, cpu = measure(fn, reps)
        rows.append((label, n, n / wall, n / cpu))

    add(f"exact, overlapping pairs ({100 * overlap_frac:.0f} % intersect)", pairs, lambda: iou_3d_batch(A, sa, B, sb, mode="exact"))
    add(f"exact, mixed pairs ({100 * mixed_frac:.0f} % intersect)", pairs, lambda: iou_3d_batch(A, sa, C, sc, mode="exact"))
    add(
        "exact, symmetric (max over 20 rotations)",
        n_sym,
        lambda: iou_3d_batch(A[:n_sym], sa[:n_sym], B[:n_sym], sb[:n_sym], mode="exact", symmetric=True),
    )
    add("nocs (literal NOCS formula)", pairs, lambda: iou_3d_batch(A, sa, B, sb, mode="nocs"))
    add("aabb", pairs, lambda: iou_3d_batch(A, sa, B, sb, mode="aabb"))

    data = synthetic_frames(frames, rng)
    n_gt = sum(f.num_gt for f in data)
    n_pred = sum(f.num_pred for f in data)
    map_rows = []
    for modes in (("exact",), ("nocs",), ("exact", "nocs")):
        wall, cpu = measure(lambda modes=modes: compute_pose_map_modes(data, iou_modes=modes), 1, warmup=False)
        map_rows.append((" + ".join(modes), wall, cpu))
    load_after = os.getloadavg()

    lines = [
        "## 3D IoU and pose mAP (`python -m benchmarks.bench_iou`)",
        "",
        f"Machine: {cpu_model()}, {os.cpu_count()} cores visible, run on 1 thread; "
        f"Python {platform.python_version()}, numpy {np.__version__}, torch {torch.__version__}. "
        f"Load average before/after: {load_before[0]:.2f} / {load_after[0]:.2f} (shared machine: CPU time "
        "is the steadier figure).",
        "",
        "| IoU, batched | pairs | pairs/s (wall) | pairs/s (CPU) |",
        "|---|---:|---:|---:|",
    ]
    lines += [f"| {label} | {n} | {w:,.0f} | {c:,.0f} |" for label, n, w, c in rows]
    lines += [
        "",
        f"Pose mAP, NOCS protocol (IoU 0..1 x 101, degrees 0..60 + 360, cm 0..10 step 0.5 + 100), "
        f"{frames} frames, {n_gt} ground-truth objects, {n_pred} detections:",
        "",
        "| IoU modes | seconds (wall) | seconds (CPU) |",
        "|---|---:|---:|",
    ]
    lines += [f"| {label} | {w:.2f} | {c:.2f} |" for label, w, c in map_rows]
    lines += [
        "",
        "Target: exact IoU >= 10,000 pairs/s on one core, batched. A symmetric pair costs 10 "
        "exact IoUs (NOCS's 20-step grid about the y axis, whose half turns give the same box) "
        "and the NOCS mode 20; in the mAP most same-class pairs are different objects, rejected "
        "by the axis-aligned pre-test before any clipping.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=20000, help="box pairs per IoU timing")
    parser.add_argument("--frames", type=int, default=1000, help="frames for the mAP timing")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per IoU figure (median)")
    parser.add_argument("--no-write", action="store_true", help=f"do not write {RESULTS}")
    args = parser.parse_args(argv)
    text = run(args.pairs, args.frames, args.repeats)
    print(text)
    if not args.no_write:
        write_section(RESULTS, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
