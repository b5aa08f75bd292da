"""The tabletop prior (``posenet/tabletop.py``) on a trained bundle: mAP on the held-out test
frames with the prior off and on, through :class:`posenet.Predictor` (what reconstruction
and ``make demo`` call).

    python -m benchmarks.bench_tabletop                                   # the shipped model
    python -m benchmarks.bench_tabletop --bundle outputs/posenet/tiny/model.pt --name tiny

Each mode runs the bundle over every test frame (``cache/datasets/bench/test``: 30 scenes x
11 views, view 0 top-down; SimKinect depth; frame ``i`` sampled with seed ``i``, as ``python
-m posenet infer``) and evaluates the NOCS protocol with the exact and the NOCS IoU
(predicted segmentation; the ground-truth-segmentation rows need the Lightning module, see
``benchmarks.train_tiny``). "off" is the network and its voting alone; "on" adds the prior:
boxes set upright on the RANSAC table plane, their height bounded by their points, their
axis and width fitted to their points, and each mug's yaw from its handle's points (the
network's point sample, then the full-resolution depth). Per-frame results go to ``outputs/tabletop/<name>/<mode>/<scene>__<view>.json``
(an interrupted run resumes; a folder with results of other weights or prior settings is
refused; ``python -m benchmarks.bench_views --results`` reads them).

Writes ``benchmarks/results/posenet_<name>_tabletop.md`` and ``.json``: the "on" figures as
``{"exact": {"pred": {...}}, "nocs": {"pred": {...}}}`` in percent (the shape of
``posenet_<name>_result.json``), the "off" ones under ``"prior_off"``, with ``frames``,
``train_minutes`` (read from ``posenet_<name>_result.json`` when there is one), ``bundle``
and the seconds per frame of each mode.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: spinning OpenMP threads on shared cores

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from benchmarks.harness import cpu_model, load_predictor_and_frames, write_section  # noqa: E402
from benchmarks.train_tiny import COLUMNS, JSON_KEYS, THESIS_SAPIEN  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
MODES = ("off", "on")
EVAL_CLASS_IDS = (1, 2, 4, 6)  # bottle, bowl, can, mug: the thesis's Table 3.2 classes


def frame_file(out: Path, image_id: str) -> Path:
    """``<scene>__<view>.json`` under ``out`` for a frame id ``<scene>/<view>``."""
    scene, view = image_id.rsplit("/", 1)
    return out / f"{scene}__{view}.json"


MARKER = "weights.sha1"


def weights_digest(state_dict) -> str:
    """SHA-1 of a bundle's weights (names, shapes and bytes, in name order): what the
    per-frame results of a folder depend on besides the voting settings."""
    import hashlib

    h = hashlib.sha1()
    for name in sorted(state_dict):
        t = state_dict[name].detach().cpu().contiguous()
        h.update(name.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def claim_folder(out: Path, tag: str) -> None:
    """Make ``out`` the results folder of ``tag`` (the weights' digest and the prior's
    settings): refuse one that holds results of something else, or results with no tag (an
    interrupted run resumes only on the same weights and settings)."""
    marker = out / MARKER
    held = any(out.glob("*.json")) if out.is_dir() else False
    if marker.is_file():
        if marker.read_text().strip() != tag:
            raise SystemExit(f"error: {out} holds results of other weights or prior settings ({marker}); "
                             "remove the folder or give another --out")
    elif held:
        raise SystemExit(f"error: {out} holds results without {MARKER} (of unknown weights); "
                         "remove the folder or give another --out")
    out.mkdir(parents=True, exist_ok=True)
    marker.write_text(tag + "\n")


def run_mode(predictor, frames, out: Path) -> tuple[float, int]:
    """Results of every frame into ``out`` (existing files kept); returns the seconds per
    newly predicted frame (nan when all were there) and the number predicted."""
    from tqdm import tqdm

    from posenet.infer import frame_result
    from posenet.metrics import write_frame_json

    out.mkdir(parents=True, exist_ok=True)
    seconds, done = 0.0, 0
    for i in tqdm(range(len(frames)), desc=out.name, unit="frame"):
        image_id = frames.refs[i].name
        path = frame_file(out, image_id)
        if path.exists():
            continue
        frame = frames[i]
        if frame.depth_noisy is None:
            raise SystemExit(f"error: {image_id}: no SimKinect depth (_depth_noisy.png) to evaluate on")
        t0 = time.perf_counter()
        detections = predictor.predict(frame.rgb, frame.depth_noisy, frame.intrinsics, seed=i, dense=False)
        seconds += time.perf_counter() - t0
        write_frame_json(path, frame_result(frame, detections, image_id))
        done += 1
    return (seconds / done if done else float("nan")), done


def figures(folder: Path) -> tuple[dict[str, dict[str, float]], int]:
    """``{mode: {json key: percent}}`` for the exact and NOCS IoU, and the frame count."""
    from posenet.metrics import compute_pose_map_modes, load_results
    from posenet.metrics.tables import reported_values

    frames = load_results(folder)
    res = compute_pose_map_modes(frames, iou_modes=("exact", "nocs"), class_ids=EVAL_CLASS_IDS)
    out = {}
    for mode in ("exact", "nocs"):
        v = reported_values(res[mode])
        out[mode] = {key: round(100 * float(v[k]), 2) for k, key in JSON_KEYS}
    return out, len(frames)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", type=Path, default=Path("models/ffb6d_8obb_tabletop.pt"))
    ap.add_argument("--name", default="shipped", help="preset name: results posenet_<name>_tabletop.{md,json}")
    ap.add_argument("--frames", type=Path, default=Path("cache/datasets/bench/test"))
    ap.add_argument("--out", type=Path, default=None, help="per-frame results (default outputs/tabletop/<name>)")
    ap.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    args = ap.parse_args(argv)

    import numpy as np
    import torch

    from posenet.voting import with_tabletop

    torch.set_num_threads(args.threads)
    loaded = load_predictor_and_frames(args.bundle, args.frames)
    if loaded is None:
        return 2
    predictor, frames = loaded
    out_root = args.out or Path("outputs/tabletop") / args.name
    weights = weights_digest(predictor.network.state_dict())
    bundle_voting = predictor.voting
    table: dict[str, dict[str, dict[str, float]]] = {}
    speed: dict[str, float] = {}
    n_frames = 0
    for mode in MODES:
        predictor.voting = with_tabletop(bundle_voting, mode)
        prior = predictor.voting.tabletop
        claim_folder(out_root / mode, f"{weights}\n{prior!r}")
        speed[mode], _ = run_mode(predictor, frames, out_root / mode)
        table[mode], n_frames = figures(out_root / mode)

    training_result = RESULTS / f"posenet_{args.name}_result.json"  # benchmarks.train_tiny's, for its wall time
    train_minutes = (json.loads(training_result.read_text()).get("train_minutes")
                     if training_result.is_file() else None)
    command = "python -m benchmarks.bench_tabletop" + ("" if args.name == "shipped" else
                                                       f" --bundle {args.bundle} --name {args.name}")

    shown = {k for k, _ in COLUMNS}  # the thesis's Table 3.2 columns
    keys = [json_key for k, json_key in JSON_KEYS if k in shown]
    header = "| pipeline, IoU | " + " | ".join(label for _, label in COLUMNS) + " |"
    lines = [
        f"## Tabletop prior on the {args.name} network: held-out test frames (`{command}`)",
        "",
        f"Machine: {cpu_model()}, {os.cpu_count()} cores; Python {platform.python_version()}, torch {torch.__version__}, "
        f"numpy {np.__version__}; torch threads {torch.get_num_threads()}. Bundle `{args.bundle}`; {n_frames} frames of "
        f"`{args.frames}` (SimKinect depth), each through `Predictor.predict` (frame i sampled with seed i).",
        "",
        "mAP (%), NOCS protocol, predicted segmentation, mean over bottle, bowl, can, mug. \"off\": the network and "
        "its voting; \"on\": with the tabletop prior (`posenet/tabletop.py`: every box within 30° of the RANSAC "
        "table normal turned upright and set on the table, its height at least its points' 98 % height, its axis "
        "and width fitted to its points as a body of revolution with the sensor's gains, each mug turned to the "
        "handle found among its points; sampled points, then full-resolution pixels; from above, a handle's "
        "free space, each mug's axis from the ring of dropped depth round its rim, and the mugs no detection holds "
        "recovered from those rings (`posenet/rim_ring.py`, `posenet/recover.py`); hidden handles point away "
        "from the camera).",
        "",
        header,
        "|---|" + "---:|" * len(keys),
    ]
    for mode in MODES:
        for iou in ("exact", "nocs"):
            v = table[mode][iou]
            lines.append(f"| prior {mode}, {iou} IoU | " + " | ".join(f"{v[k]:.1f}" for k in keys) + " |")
    for label, vals in THESIS_SAPIEN.items():
        if "GTseg" not in label:
            lines.append(f"| {label}, NOCS IoU | " + " | ".join(f"{x:.1f}" for x in vals) + " |")
    lines += [
        "",
        f"Seconds per frame (prediction only, 2 threads): off {speed['off']:.3f}, on {speed['on']:.3f} "
        "(nan: every frame's result was already there, from an earlier run).",
        "",
        "The prior uses what every scene of `data.scenes` satisfies: objects stand upright on the table. "
        "The thesis's network has no such step; a scene with a lying object keeps that object's voted box "
        "(beyond 30° of the table normal).",
    ]
    payload = {
        "exact": {"pred": table["on"]["exact"]},
        "nocs": {"pred": table["on"]["nocs"]},
        "prior_off": {"exact": {"pred": table["off"]["exact"]}, "nocs": {"pred": table["off"]["nocs"]}},
        "frames": n_frames,
        "train_minutes": train_minutes,
        "bundle": str(args.bundle),
        "seconds_per_frame": speed,
        "machine": cpu_model(),
        "command": command,
    }
    path = write_section(RESULTS / f"posenet_{args.name}_tabletop.md", "\n".join(lines) + "\n", payload)
    print("\n".join(lines))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
