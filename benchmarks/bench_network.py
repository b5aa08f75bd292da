"""FFB6D-8OBB network and voting speed on this CPU, at the tiny and full sizes.

Run ``python -m benchmarks.bench_network``; prints a Markdown section and writes it to
``benchmarks/results/network.md``. Measures, with ``torch.set_num_threads(2)`` by default:

* parameter counts of ``FFB6DConfig.full()`` and ``FFB6DConfig.tiny()`` (FFB6D: 33.8 M);
* training throughput: forward + loss + backward + Adam step, samples per second;
* inference: network forward (eval, no grad, neighbour search included) and voting +
  box fit, frames per second;
* the same on the GPU when CUDA is available (full size with FFB6D's batch of 3). Voting runs on ground-truth votes plus 5 mm noise of the
  same synthetic frames (an untrained network's outputs would time clustering of noise,
  not of objects), so its figure is that of a well-trained model.

Inputs are synthetic ray-cast box scenes (:mod:`posenet.network.synthetic`), 5 objects per
frame. The full size (640x480, 12800 points) takes seconds per sample on a laptop CPU, so
only a couple of iterations are timed. About 2 minutes by default on an idle 2-core machine.
"""

from __future__ import annotations

import os

# Idle OpenMP threads must sleep, not spin: on a shared machine, spinning threads that
# compete with other processes made small ops 50x slower here. Set before torch loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from benchmarks.harness import (
    cpu_model,  # noqa: E402
    write_section,  # noqa: E402
)
from posenet.losses import PoseLoss  # noqa: E402
from posenet.network.ffb6d import FFB6D, FFB6DConfig  # noqa: E402
from posenet.network.synthetic import synthetic_box_batch  # noqa: E402
from posenet.voting import VotingConfig, vote_poses  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "network.md"
FFB6D_REPORTED_PARAMS = 33.8e6


def timed(fn: Callable[[], object], iterations: int, device: torch.device) -> tuple[float, float]:
    """(median wall seconds, median process CPU seconds) per call, after one warm-up call."""

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    fn()
    sync()
    wall, cpu = [], []
    for _ in range(iterations):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        sync()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def noisy_gt_outputs(batch: dict[str, torch.Tensor], noise: float = 0.005) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {
        "seg_logits": torch.nn.functional.one_hot(batch["labels"], 7).permute(0, 2, 1).float() * 6.0,
        "ctr_offsets": batch["ctr_offsets"] + noise * torch.randn(batch["ctr_offsets"].shape, generator=g),
        "kp_offsets": batch["kp_offsets"] + noise * torch.randn(batch["kp_offsets"].shape, generator=g),
    }


def bench_size(
    name: str, cfg: FFB6DConfig, train_batch: int, iterations: int, device: torch.device
) -> dict[str, float]:
    torch.manual_seed(0)
    net = FFB6D(cfg).to(device)
    H, W, N = cfg.image_height, cfg.image_width, cfg.n_points
    train = {k: v.to(device) for k, v in synthetic_box_batch(train_batch, H, W, N, n_objects=5, seed=1).items()}
    frame = {k: v.to(device) for k, v in synthetic_box_batch(1, H, W, N, n_objects=5, seed=2).items()}
    loss_fn = PoseLoss()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)

    def train_step() -> None:
        net.train()
        loss = loss_fn(net(train), train)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    def forward() -> None:
        net.eval()
        with torch.no_grad():
            net(frame)

    outputs = noisy_gt_outputs(frame)
    n_det = len(vote_poses(outputs, frame["cloud"], VotingConfig())[0])

    def vote() -> None:
        vote_poses(outputs, frame["cloud"], VotingConfig())

    tw, tc = timed(train_step, iterations, device)
    fw, fc = timed(forward, iterations, device)
    vw, vc = timed(vote, max(iterations, 3), device)
    return {
        "name": name,
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU",
        "params": net.num_parameters(),
        "size": f"{W}x{H}, {N} points",
        "train_batch": train_batch,
        "train_sps": train_batch / tw,
        "train_sps_cpu": train_batch / tc,
        "fwd_ms": 1000 * fw,
        "vote_ms": 1000 * vw,
        "fps": 1.0 / (fw + vw),
        "fwd_cpu_ms": 1000 * fc,
        "vote_cpu_ms": 1000 * vc,
        "detections": n_det,
    }


def run(threads: int, tiny_iterations: int, full_iterations: int, skip_full: bool, gpu_iterations: int) -> str:
    load_before = os.getloadavg()
    torch.set_num_threads(threads)
    cpu = torch.device("cpu")
    rows = [bench_size("tiny", FFB6DConfig.tiny(), 4, tiny_iterations, cpu)]
    rows[-1]["threads"] = threads
    if not skip_full:
        rows.append(bench_size("full", FFB6DConfig.full(), 1, full_iterations, cpu))
        rows[-1]["threads"] = threads
    if torch.cuda.is_available() and gpu_iterations > 0:
        gpu = torch.device("cuda")
        for name, cfg, b in (("tiny", FFB6DConfig.tiny(), 4), ("full", FFB6DConfig.full(), 3)):
            rows.append(bench_size(name, cfg, b, gpu_iterations, gpu))
            rows[-1]["threads"] = "-"
    load_after = os.getloadavg()
    n_full = rows[-1]["params"] if not skip_full else FFB6D(FFB6DConfig.full()).num_parameters()
    lines = [
        "## FFB6D-8OBB network and voting (`python -m benchmarks.bench_network`)",
        "",
        f"Machine: {cpu_model()}, {os.cpu_count()} cores visible; "
        f"Python {platform.python_version()}, torch {torch.__version__}, numpy {np.__version__}. "
        f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}. "
        f"Load average before/after: {load_before[0]:.2f} / {load_after[0]:.2f} "
        "(a shared machine: figures taken under load are lower bounds).",
        "",
        f"Parameters: full {n_full / 1e6:.2f} M (FFB6D reports {FFB6D_REPORTED_PARAMS / 1e6:.1f} M), "
        f"tiny {rows[0]['params'] / 1e6:.2f} M.",
        "",
        "| size | device | input | threads | train batch | train samples/s | forward ms | voting ms | forward + voting fps | detections |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['device']} | {r['size']} | {r['threads']} | {r['train_batch']} | {r['train_sps']:.2f} | {r['fwd_ms']:.0f} | "
            f"{r['vote_ms']:.0f} | {r['fps']:.2f} | {r['detections']} / 5 |"
        )
    lines += [
        "",
        "Train = forward + focal/L1 loss + backward + Adam step (BatchNorm in training mode). "
        "Forward includes every neighbour search (exact kNN in torch: RandLA-Net levels and "
        "the pixel <-> point fusion links). Voting = per-class mean shift of the centre votes, "
        "per-corner mean shift, box fit and NOCS decomposition, run on ground-truth votes "
        "plus 5 mm Gaussian noise of 5-box synthetic frames. Process CPU time per call "
        "(all threads): "
        + ", ".join(
            f"{r['name']} forward {r['fwd_cpu_ms']:.0f} ms, voting {r['vote_cpu_ms']:.0f} ms"
            for r in rows
            if r["device"] == "CPU"
        )
        + ".",
        "",
        (
            "No CUDA device in this run: GPU figures (target: >= 30 frames/s end to end on one H100 at "
            "640x480 and 12800 points) need `python -m benchmarks.bench_network` on a GPU machine."
            if not torch.cuda.is_available()
            else "GPU rows: CUDA synchronised around each timed call; train batch 3 at the full size (FFB6D's per-GPU batch)."
        ),
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument("--tiny-iterations", type=int, default=3, help="timed calls at the tiny size (median)")
    parser.add_argument("--full-iterations", type=int, default=2, help="timed calls at the full size (median)")
    parser.add_argument("--skip-full", action="store_true", help="only the tiny size on the CPU")
    parser.add_argument("--gpu-iterations", type=int, default=20, help="timed calls per GPU figure (0: no GPU rows)")
    parser.add_argument("--no-write", action="store_true", help=f"do not write {RESULTS}")
    args = parser.parse_args(argv)
    text = run(args.threads, args.tiny_iterations, args.full_iterations, args.skip_full, args.gpu_iterations)
    print(text)
    if not args.no_write:
        write_section(RESULTS, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
