"""A pose-network preset trained on the benchmark train scenes within its time budget,
evaluated on the held-out test scenes (unseen object models), next to the thesis's Table 3.2.

    python -m data generate --config configs/data/bench.yaml --out cache/datasets/bench   # once
    python -m benchmarks.train_tiny                     # tiny.yaml: fit (30 min budget), predict, evaluate, export
    python -m benchmarks.train_tiny --config configs/posenet/shipped.yaml --name shipped \
        --export models/ffb6d_8obb_shipped.pt          # the shipped model (2 h budget)
    python -m benchmarks.train_tiny --resume ...        # continue a killed fit from its last.ckpt

Runs, as separate processes (the commands are printed, and can be run by hand):

1. ``python -m posenet fit --config configs/posenet/tiny.yaml`` (stops at the config's
   ``max_time`` of 30 minutes, or its ``max_epochs``);
2. ``python -m posenet predict`` with ``last.ckpt`` (the end of the budget; not the
   checkpoint the validation picked, since validation uses the same test scenes) on all
   test frames, writing per-frame results with the predicted and the ground-truth
   segmentation;
3. ``python -m posenet evaluate`` on both, with the exact and the NOCS IoU;
4. ``python -m posenet export`` to ``<out>/model.pt`` and the end-to-end inference speed of
   that bundle on test frames;

then writes ``benchmarks/results/posenet_<name>_result.md`` and ``.json`` (mAP in percent
per IoU mode and segmentation, ``frames``, ``train_minutes``, ``bundle``). ``--skip-fit``
re-evaluates an existing run.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import platform  # noqa: E402
import shlex  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import yaml  # noqa: E402

from benchmarks.harness import (
    cpu_model,  # noqa: E402
    write_section,  # noqa: E402
)

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
COLUMNS = (("iou25", "IoU25"), ("iou50", "IoU50"), ("iou75", "IoU75"), ("5deg5cm", "5°5cm"),
           ("10deg5cm", "10°5cm"), ("10deg10cm", "10°10cm"))
JSON_KEYS = (("iou25", "IoU25"), ("iou50", "IoU50"), ("iou75", "IoU75"), ("5deg2cm", "5deg2cm"),
             ("5deg5cm", "5deg5cm"), ("10deg2cm", "10deg2cm"), ("10deg5cm", "10deg5cm"), ("10deg10cm", "10deg10cm"))
THESIS_SAPIEN = {
    "FFB6D-8OBB (thesis, SAPIEN)": (77.3, 71.9, 56.8, 71.2, 76.8, 78.1),
    "FFB6D-8OBB GTseg (thesis, SAPIEN)": (96.7, 92.0, 72.1, 78.6, 83.9, 84.5),
}


def run(cmd: list[str], log: Path) -> float:
    """Run ``cmd`` in the repository, tee-ing output to ``log``; returns seconds. Raises on failure."""
    print("$ " + shlex.join(cmd), flush=True)
    log.parent.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    with open(log, "a", encoding="utf-8") as f:
        f.write("$ " + shlex.join(cmd) + "\n")
        f.flush()
        proc = subprocess.run(cmd, cwd=REPO, stdout=f, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise SystemExit(f"command failed ({proc.returncode}); see {log}")
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", type=Path, default=REPO / "configs" / "posenet" / "tiny.yaml")
    ap.add_argument("--name", default=None, help="preset name in the results (default: the config's stem)")
    ap.add_argument("--out", type=Path, default=None, help="run folder (default: the config's default_root_dir)")
    ap.add_argument("--skip-fit", action="store_true", help="evaluate the existing last.ckpt only")
    ap.add_argument("--ckpt", type=Path, default=None,
                    help="with --skip-fit: evaluate this checkpoint of the run instead of last.ckpt "
                         "(e.g. the shipped run's step checkpoint that ends the tiny preset's schedule)")
    ap.add_argument("--resume", action="store_true", help="continue the fit from last.ckpt (its time budget included)")
    ap.add_argument("--export", type=Path, default=None, help="also copy the exported bundle here (e.g. models/NAME.pt)")
    ap.add_argument("--result", type=Path, default=None,
                    help="Markdown file to write (default: benchmarks/results/posenet_<name>_result.md)")
    ap.add_argument("--fps-frames", type=int, default=30, help="test frames for the inference speed (0: skip)")
    args = ap.parse_args(argv)
    name = args.name or args.config.stem
    result_md = args.result or RESULTS / f"posenet_{name}_result.md"

    cfg = yaml.safe_load(args.config.read_text())
    out = Path(args.out or cfg["trainer"]["default_root_dir"])
    ckpt_dir = out / "checkpoints" if args.out else Path(cfg["checkpoint"]["dirpath"])
    data = cfg["data"]
    for key in ("train_root", "test_root"):
        if not (REPO / data[key]).exists():
            print(f"error: {data[key]} does not exist; generate it first:\n"
                  "  python -m data generate --config configs/data/bench.yaml --out cache/datasets/bench",
                  file=sys.stderr)
            return 2
    py = [sys.executable, "-m", "posenet"]
    cfg_arg = ["--config", str(args.config)]
    if args.out:  # everything the run writes goes under --out, never over the config's run
        cfg_arg += ["--trainer.default_root_dir", str(out), "--trainer.logger.init_args.save_dir", str(out),
                    "--checkpoint.dirpath", str(ckpt_dir), "--results.output_dir", str(out / "predictions")]
    log = out / "train_tiny.log"
    fit_s = None
    last = ckpt_dir / "last.ckpt"
    if args.ckpt is not None:
        if not args.skip_fit:
            print("error: --ckpt needs --skip-fit (it names a checkpoint of a finished run)", file=sys.stderr)
            return 2
        last = args.ckpt
    if not args.skip_fit:
        resume = ["--ckpt_path", str(last)] if args.resume and (REPO / last).is_file() else []
        fit_s = run([*py, "fit", *cfg_arg, *resume], log)
        if resume:  # the budget spans the runs: report the whole fit
            fit_s = _earlier_fit_seconds(REPO / out, REPO / last) or fit_s
    if not (REPO / last).is_file():
        print(f"error: no {last}", file=sys.stderr)
        return 2
    if fit_s is None:
        fit_s = _earlier_fit_seconds(REPO / out, REPO / last)
    results = out / ("test_results" if args.ckpt is None else f"test_results_{name}")
    pred_s = run([*py, "predict", *cfg_arg, "--ckpt_path", str(last), "--results.output_dir", str(results),
                  "--trainer.logger", "false"], log)
    for variant in ("pred", "gtseg"):
        run([*py, "evaluate", str(results / variant), "--iou", "exact,nocs", "--out", str(out / f"eval_{variant}" if args.ckpt is None else out / f"eval_{name}_{variant}")], log)
    bundle = out / ("model.pt" if args.ckpt is None else f"model_{name}.pt")
    run([*py, "export", "--ckpt", str(last), "--out", str(bundle)], log)

    import numpy as np
    import torch

    from posenet.metrics import compute_pose_map_modes, load_results
    from posenet.metrics.tables import reported_values

    rows = []
    n_frames = 0
    figures: dict[str, dict[str, dict[str, float]]] = {"exact": {}, "nocs": {}}
    for variant, label in (("pred", f"FFB6D-8OBB {name} (ours)"), ("gtseg", f"FFB6D-8OBB {name} GTseg (ours)")):
        frames = load_results(REPO / results / variant)
        n_frames = len(frames)
        res = compute_pose_map_modes(frames, iou_modes=("nocs", "exact"), class_ids=cfg["model"]["eval_class_ids"])
        for mode in ("nocs", "exact"):
            v = reported_values(res[mode])
            rows.append((f"{label}, {mode} IoU", tuple(100 * v[k] for k, _ in COLUMNS)))
            figures[mode][variant] = {json_key: round(100 * float(v[k]), 2) for k, json_key in JSON_KEYS}
    ck = torch.load(REPO / last, map_location="cpu", weights_only=True)
    steps, epoch = int(ck["global_step"]), int(ck["epoch"])

    fps_line = ""
    if args.fps_frames > 0:
        from benchmarks.bench_posenet import dataset_frames, inference_fps
        from posenet.predictor import Predictor

        torch.set_num_threads(2)
        pred = Predictor.from_checkpoint(REPO / bundle)
        frames = dataset_frames(REPO / data["test_root"], args.fps_frames)
        fps, n_det = inference_fps(pred, frames, len(frames), False, "cpu")
        fps_dense, _ = inference_fps(pred, frames, len(frames), True, "cpu")
        fps_line = (f"End-to-end inference of the exported bundle (`Predictor.predict`, 640x480 RGB-D in, 2 threads): "
                    f"{fps:.2f} frames/s, {fps_dense:.2f} with dense instance points; {n_det:.1f} detections per frame.")

    def fmt(vals: tuple[float, ...]) -> str:
        return " | ".join(f"{x:.1f}" for x in vals)

    header = "| method | " + " | ".join(c for _, c in COLUMNS) + " |"
    table = [header, "|---|" + "---:|" * len(COLUMNS)]
    table += [f"| {name} | {fmt(vals)} |" for name, vals in rows]
    table += [f"| {name} | {fmt(vals)} |" for name, vals in THESIS_SAPIEN.items()]
    n_train_frames = _count_frames(REPO / data["train_root"])
    net = cfg["model"]["network"]
    n_params = sum(v.numel() for v in torch.load(REPO / bundle, weights_only=True)["state_dict"].values())
    fit_text = f"{fit_s / 60:.1f} min wall" if fit_s is not None else "an earlier run of unknown length"
    budget = _budget_text(cfg["trainer"].get("max_time"))
    command = "python -m benchmarks.train_tiny" + ("" if name == "tiny" else f" --config {args.config} --name {name}")
    lines = [
        f"## FFB6D-8OBB {name}: trained <= {budget} on a CPU, held-out test scenes (`{command}`)",
        "",
        f"Machine: {cpu_model()}, {os.cpu_count()} cores; Python {platform.python_version()}, torch {torch.__version__}, "
        f"numpy {np.__version__}. Training: `{args.config.relative_to(REPO) if args.config.is_absolute() else args.config}` "
        f"({fit_text}, {steps} optimiser steps, {epoch + 1} epoch(s) started, batch {data['batch_size']}); "
        f"evaluation: `last.ckpt` on all {n_frames} test frames ({pred_s / 60:.1f} min for predict).",
        "",
        "mAP (%), NOCS protocol (pose matched among IoU-0.1 matches), mean over bottle, bowl, can, mug. "
        "`nocs IoU` is NOCS's box IoU (its axis bug included), how the thesis computed Table 3.2; "
        "`exact IoU` is the true oriented-box IoU.",
        "",
        *table,
        "",
        "Differences in setup (ours vs the thesis's SAPIEN rows):",
        f"- Network: the {name} preset ({n_params / 1e6:.2f} M parameters, {net['image_width']}x{net['image_height']} "
        f"image, {net['n_points']} points) vs FFB6D's full size (33.8 M, ResNet-34, 640x480, 12800 points).",
        f"- Training data: {n_train_frames} frames (80 train scenes x 31 views, `configs/data/bench.yaml`) vs "
        f"80 scenes x 1201 views (~96k frames); {fit_text} on 2 CPU cores vs GPU training to convergence.",
        f"- Test data: {n_frames} frames (30 test scenes x 11 views) vs 30 scenes x 121 views; both with models of "
        "the test split only (unseen in training) and SimKinect depth noise.",
        "- Object models: the project's procedural generators (`data.objects`), not the thesis's model set; "
        "the thesis's counts per category are kept (`configs/data/bench.yaml`, `counts_scale: 1`).",
        f"- Schedule: Adam with CyclicLR ({cfg['model']['lr_schedule']}, {cfg['model']['base_lr']:g}..{cfg['model']['lr']:g}, "
        f"half cycle {cfg['model'].get('cycle_step_size')} steps) like FFB6D's (1e-5..1e-3, three cycles), "
        f"{cfg['trainer']['max_epochs']} epochs within the {cfg['trainer']['max_time']} time budget.",
    ]
    if args.ckpt is not None:
        lines += ["", f"The weights are the step-{steps} checkpoint `{args.ckpt}` of the longer run in `{out}`, "
                  "whose config differs from this one only in its budget, epochs, paths and step checkpoints "
                  "(for the tiny preset and the shipped run: "
                  "`tests/posenet/test_cli.py::test_shipped_config_is_the_tiny_run_continued`): same seed, data "
                  f"order and schedule, so its state at step {steps} is this config's end state; the wall time is "
                  "the longer run's up to that checkpoint."]
    if fps_line:
        lines += ["", fps_line]
    shipped = bundle
    if args.export is not None:
        import shutil

        (REPO / args.export).parent.mkdir(parents=True, exist_ok=True)
        tmp = (REPO / args.export).with_suffix(".tmp")
        shutil.copyfile(REPO / bundle, tmp)
        tmp.replace(REPO / args.export)
        shipped = args.export
    evals = "eval" if args.ckpt is None else f"eval_{name}"
    lines += ["", f"Reports: `{out}/{evals}_pred/summary.md`, `{out}/{evals}_gtseg/summary.md`; bundle `{shipped}`"
              + ("." if args.ckpt is None else f", from `{args.ckpt}`.")]
    text = "\n".join(lines) + "\n"
    payload = {**figures, "frames": n_frames, "train_minutes": None if fit_s is None else round(fit_s / 60, 1),
               "steps": steps, "bundle": str(shipped), "config": str(args.config), "machine": cpu_model()}
    write_section(result_md, text, payload)
    print(text)
    return 0


def _budget_text(max_time: str | None) -> str:
    """'30 min' / '2 h' from Lightning's ``DD:HH:MM:SS``."""
    if not max_time:
        return "its epoch budget"
    d, h, m, s = (int(x) for x in str(max_time).split(":"))
    minutes = (d * 24 + h) * 60 + m + s / 60
    return f"{minutes / 60:g} h" if minutes >= 60 and minutes % 60 == 0 else f"{minutes:g} min"


def _earlier_fit_seconds(out: Path, last: Path) -> float | None:
    """Wall time of a fit, resumed parts included: from the creation of its first TensorBoard
    event file (named ``events.out.tfevents.<unix time>...``; a resumed fit adds a new
    version folder) to the time the checkpoint ``last`` was written."""
    starts = []
    for p in out.glob("tb/*/events.out.tfevents.*"):
        try:
            starts.append(float(p.name.split(".")[3]))
        except (IndexError, ValueError):
            continue
    if not starts:
        return None
    return last.stat().st_mtime - min(starts)


def _count_frames(root: Path) -> int:
    return sum(1 for _ in root.rglob("*_meta.json"))


if __name__ == "__main__":
    sys.exit(main())
