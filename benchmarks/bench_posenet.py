"""Pose module throughput: training samples/s (Lightning) and end-to-end inference frames/s.

    python -m benchmarks.bench_posenet                       # CPU, tiny and full sizes
    python -m benchmarks.bench_posenet --device cuda         # one GPU (target: >= 30 fps full size)
    python -m benchmarks.bench_posenet --bundle outputs/posenet/tiny/model.pt --frames cache/datasets/bench/test

Training: ``Trainer.fit`` of :class:`posenet.module.PoseModule` (forward, FFB6D loss,
backward, Adam, CyclicLR, logging) on synthetic box scenes in the data module's batch
format (:mod:`posenet.network.synthetic`), timed per optimiser step after a warm-up step;
data loading is not included.

Inference: :meth:`posenet.Predictor.predict` from a uint8 RGB image, float depth and the
intrinsics of a 640x480 frame: ``prepare_inputs`` (resize, back-projection, normals,
point sample), the network, voting (mean shift, corner voting, box fit) and the
detections, with and without the dense instance points (nearest-sample propagation to
every valid pixel). Without ``--bundle`` the weights are random except that the offset
heads are set to vote an 8 cm box around every point, so that clustering, corner voting
and the box fit all run; the random segmentation puts most points into object classes,
which makes voting costlier than for a trained model. With ``--bundle`` and ``--frames``
a trained model runs on real frames.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: spinning OpenMP threads on shared cores

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from benchmarks.harness import (
    cpu_model,  # noqa: E402
    write_section,  # noqa: E402
)
from data.sampling import InputConfig  # noqa: E402
from posenet.network import FFB6D, FFB6DConfig  # noqa: E402
from posenet.network.synthetic import synthetic_box_batch  # noqa: E402
from posenet.predictor import Predictor  # noqa: E402
from posenet.voting import VotingConfig  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "posenet.md"
CORNER_SIGNS = torch.tensor([[+1, +1, +1], [+1, +1, -1], [-1, +1, +1], [-1, +1, -1],
                             [+1, -1, +1], [+1, -1, -1], [-1, -1, +1], [-1, -1, -1]], dtype=torch.float32)


def machine(device: str) -> str:
    cpu = cpu_model()
    gpu = f", GPU {torch.cuda.get_device_name(0)}" if device == "cuda" and torch.cuda.is_available() else ""
    return (f"{cpu}, {os.cpu_count()} cores visible{gpu}; Python {platform.python_version()}, torch {torch.__version__}, "
            f"numpy {np.__version__}; torch threads {torch.get_num_threads()}, OMP_WAIT_POLICY="
            f"{os.environ.get('OMP_WAIT_POLICY')}")


def sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def train_throughput(cfg: FFB6DConfig, batch_size: int, steps: int, device: str, precision: str) -> float:
    """Samples/s of PoseModule training steps (after one warm-up step)."""
    import lightning as L
    from torch.utils.data import DataLoader

    from posenet.module import PoseModule

    data = [synthetic_box_batch(batch_size, cfg.image_height, cfg.image_width, cfg.n_points, n_objects=5, seed=s)
            for s in range(steps + 1)]
    times: list[float] = []

    class Clock(L.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            sync(device)
            self.t = time.perf_counter()

        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
            sync(device)
            times.append(time.perf_counter() - self.t)

    module = PoseModule(network=cfg, cycle_step_size=100)
    trainer = L.Trainer(accelerator="gpu" if device == "cuda" else "cpu", devices=1, precision=precision,
                        max_steps=steps + 1, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, limit_val_batches=0, callbacks=[Clock()])
    trainer.fit(module, DataLoader(data, batch_size=None))
    return batch_size * len(times[1:]) / sum(times[1:])


def box_voting_network(cfg: FFB6DConfig, seed: int = 0) -> FFB6D:
    """Random weights; offset heads vote an 8 cm box around each point (see the module docstring)."""
    torch.manual_seed(seed)
    net = FFB6D(cfg)
    with torch.no_grad():
        for head in (net.heads.ctr, net.heads.kp):
            head.net[-1].weight.mul_(0.01)
            head.net[-1].bias.zero_()
        net.heads.kp.net[-1].bias.copy_((-0.04 * CORNER_SIGNS).reshape(-1))
    return net


def synthetic_frames(n: int, width: int = 640, height: int = 480) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    frames = []
    for s in range(n):
        b = synthetic_box_batch(1, height, width, 64, n_objects=6, seed=100 + s)
        rgb = (b["rgb"][0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        frames.append((rgb, b["xyz_map"][0, 2].numpy().astype(np.float32), b["intrinsics"][0].double().numpy()))
    return frames


def dataset_frames(root: Path, n: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    from data.datasets import FrameDataset

    ds = FrameDataset(root)
    picks = np.linspace(0, len(ds) - 1, min(n, len(ds))).round().astype(int)
    out = []
    for i in picks:
        f = ds[int(i)]
        out.append((f.rgb, f.depth_noisy if f.depth_noisy is not None else f.depth, f.intrinsics))
    return out


def inference_fps(pred: Predictor, frames, iters: int, dense: bool, device: str, warmup: bool = True) -> tuple[float, float]:
    """(frames/s, mean detections) of Predictor.predict (after one warm-up call)."""
    if warmup:
        pred.predict(*frames[0], dense=dense)
    n_det = 0
    sync(device)
    t = time.perf_counter()
    for i in range(iters):
        n_det += len(pred.predict(*frames[i % len(frames)], dense=dense))
        sync(device)
    return iters / (time.perf_counter() - t), n_det / iters


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    ap.add_argument("--sizes", default="tiny,full", help="comma-separated: tiny, full")
    ap.add_argument("--threads", type=int, default=2, help="torch intra-op threads (CPU)")
    ap.add_argument("--bundle", type=Path, default=None, help="trained bundle (or .ckpt) for the inference figures")
    ap.add_argument("--frames", type=Path, default=None, help="dataset folder to take inference frames from")
    ap.add_argument("--out", type=Path, default=RESULTS, help="Markdown section to write")
    args = ap.parse_args(argv)
    if args.device == "cuda" and not torch.cuda.is_available():
        print("error: --device cuda but torch sees no CUDA device", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    gpu = args.device == "cuda"
    load_before = os.getloadavg()[0]
    rows = []
    for size in [s.strip() for s in args.sizes.split(",") if s.strip()]:
        cfg = {"tiny": FFB6DConfig.tiny, "full": FFB6DConfig.full}[size]()
        # Full size on a CPU: a few iterations only (seconds per step).
        batch, steps, iters = ((3, 20, 50) if gpu else (1, 1, 2)) if size == "full" else ((4, 20, 50) if gpu else (4, 6, 20))
        precision = "bf16-mixed" if gpu else "32-true"
        sps = train_throughput(cfg, batch, steps, args.device, precision)
        if args.bundle is not None:
            pred = Predictor.from_checkpoint(args.bundle, device=args.device)
            source = f"trained `{args.bundle}`"
            if pred.network_config != cfg:
                source += " (its own sizes)"
        else:
            inputs = InputConfig(image_size=(cfg.image_width, cfg.image_height), n_points=cfg.n_points)
            pred = Predictor(box_voting_network(cfg), inputs, VotingConfig(), device=args.device)
            source = "random weights, box-voting heads"
        frames = dataset_frames(args.frames, 10) if args.frames else synthetic_frames(3)
        fps_dense, n_det = inference_fps(pred, frames, iters, True, args.device)
        fps_sparse, _ = inference_fps(pred, frames, iters, False, args.device, warmup=False)
        h0, w0 = frames[0][1].shape
        rows.append(f"| {size} | {args.device.upper()} | {cfg.image_width}x{cfg.image_height}, {cfg.n_points} points | "
                    f"{precision} | {batch} | {sps:.2f} | {w0}x{h0} | {fps_sparse:.2f} | {fps_dense:.2f} | "
                    f"{n_det:.1f} | {source} |")
        print(rows[-1], flush=True)
    load_after = os.getloadavg()[0]
    frames_desc = f"frames of `{args.frames}`" if args.frames else "synthetic 640x480 box scenes (6 boxes on a plane)"
    lines = [
        "## Pose module: training and end-to-end inference (`python -m benchmarks.bench_posenet`)"
        if args.bundle is None else
        f"## Pose module with trained weights (`python -m benchmarks.bench_posenet --bundle {args.bundle} ...`)",
        "",
        f"Machine: {machine(args.device)}. Load average before/after: {load_before:.2f} / {load_after:.2f} "
        "(a shared machine: figures taken under load are lower bounds).",
        "",
        "| size | device | network input | precision | train batch | train samples/s | frame | "
        "inference fps | inference fps, dense points | detections/frame | weights |",
        "|---|---|---|---|---:|---:|---|---:|---:|---:|---|",
        *rows,
        "",
        "Training = `Trainer.fit` steps of `PoseModule` (forward, loss, backward, Adam + CyclicLR, logging) on "
        "synthetic batches, after one warm-up step; data loading excluded. Inference = `Predictor.predict` on "
        f"{frames_desc}: `prepare_inputs` (resize, back-projection, normals, sampling), network, voting and "
        "`Detection`s; 'dense points' adds the propagation of instance labels to every valid pixel of the "
        "original image (cKDTree). Random-weight runs vote boxes around every point with a random segmentation, "
        "costlier for the voting than a trained model.",
    ]
    if not gpu:
        lines += ["", "GPU figures (target: >= 30 frames/s end to end on one H100 at 640x480 and 12800 points) "
                  "need `python -m benchmarks.bench_posenet --device cuda` on a GPU machine."]
    text = "\n".join(lines) + "\n"
    print(text)
    write_section(args.out, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
