"""SimKinect speed on one CPU core: fast numpy/OpenCV vs the reference loops, plus torch.

Run ``python -m benchmarks.bench_simkinect``; prints a Markdown section and writes it to
``benchmarks/results/simkinect.md``. Takes about a minute (the reference is timed on a
few frames only).
"""

from __future__ import annotations

import os

from benchmarks.harness import cpu_model, pin_threads, write_section

pin_threads(force=True)  # one thread each, whatever the caller set: before numpy / torch create their pools

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numba  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from data.simkinect import KinectNoiseParams, add_kinect_noise, add_kinect_noise_reference  # noqa: E402
from data.simkinect.fast import noise_from_draws, noise_from_draws_numpy  # noqa: E402
from data.simkinect.normals import standard_normal  # noqa: E402
from data.simkinect.params import checked_depth  # noqa: E402
from data.simkinect.torch_noise import add_kinect_noise_torch  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "simkinect.md"
HEIGHT, WIDTH = 480, 640


def tabletop_depth(height: int = HEIGHT, width: int = WIDTH) -> np.ndarray:
    """A (H, W) float32 depth image (m) like a rendered tabletop: tilted table, a few
    round objects, an invalid band beyond the table's far edge."""
    yy, xx = np.mgrid[:height, :width].astype(np.float64)
    depth = 0.6 + 0.9 * (1 - yy / height) ** 2 + 0.0002 * (xx - width / 2)
    for cy, cx, r in [(300, 200, 60), (260, 420, 45), (350, 520, 35), (220, 300, 30)]:
        d2 = (yy - cy) ** 2 + (xx - cx) ** 2
        inside = d2 < r * r
        depth[inside] -= np.sqrt(r * r - d2[inside]) * 0.0015
    depth[: height // 10] = 0.0
    return depth.astype(np.float32)


@dataclass
class Timing:
    """Per-call times in ms: wall clock and this thread's CPU time (which leaves out the
    time the scheduler gave to other jobs on these shared cores)."""

    wall_median: float
    wall_min: float
    cpu_median: float
    calls: int


def _times(fn: Callable[[], object], repeats: int) -> tuple[list[float], list[float]]:
    wall, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.thread_time(), time.perf_counter()
        fn()
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    return wall, cpu


def _timing(wall: list[float], cpu: list[float]) -> Timing:
    return Timing(statistics.median(wall), min(wall), statistics.median(cpu), len(wall))


def measure(fn: Callable[[], object], repeats: int, warmup: int = 2) -> Timing:
    for _ in range(warmup):
        fn()
    return _timing(*_times(fn, repeats))


def measure_interleaved(
    fast: Callable[[], object], slow: Callable[[], object], fast_repeats: int, slow_repeats: int
) -> tuple[Timing, Timing]:
    """Alternate blocks of ``fast`` calls with single ``slow`` calls, so that a change of
    load on the shared cores hits both alike."""
    fast()
    walls: tuple[list[float], list[float], list[float], list[float]] = ([], [], [], [])
    block = max(1, fast_repeats // slow_repeats)
    for _ in range(slow_repeats):
        fw, fc = _times(fast, block)
        sw, sc = _times(slow, 1)
        walls[0].extend(fw), walls[1].extend(fc), walls[2].extend(sw), walls[3].extend(sc)
    return _timing(walls[0], walls[1]), _timing(walls[2], walls[3])


def run(repeats: int, reference_frames: int, torch_batch: int) -> str:
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    load_before = os.getloadavg()
    depth = tabletop_depth()
    p = KinectNoiseParams()

    same = np.array_equal(
        add_kinect_noise(depth, np.random.default_rng(0)),
        add_kinect_noise_reference(depth, np.random.default_rng(0)),
    )

    rng = np.random.default_rng(1)
    fast, ref = measure_interleaved(
        lambda: add_kinect_noise(depth, rng),
        lambda: add_kinect_noise_reference(depth, rng),
        repeats,
        reference_frames,
    )

    def numpy_draws() -> None:
        rng.standard_normal((HEIGHT, WIDTH, 2))
        rng.standard_normal((HEIGHT, WIDTH))

    alone = measure(lambda: add_kinect_noise(depth, rng), repeats)
    drawn_numpy = measure(numpy_draws, repeats)
    drawn = measure(lambda: standard_normal(rng, 3 * HEIGHT * WIDTH), repeats)
    clean = checked_depth(depth)
    raw_shifts = rng.standard_normal((HEIGHT, WIDTH, 2))
    shifts = (raw_shifts * p.shift_std).astype(np.float32)
    noise = rng.normal(size=(HEIGHT, WIDTH))
    model = measure(lambda: noise_from_draws(clean, raw_shifts, noise, p, shift_scale=p.shift_std), repeats)
    vectorised = measure(lambda: noise_from_draws_numpy(clean, shifts, noise, p), max(5, repeats // 4))
    sfc = np.random.Generator(np.random.SFC64(1))
    fast_sfc = measure(lambda: add_kinect_noise(depth, sfc), repeats)

    batch = torch.from_numpy(np.stack([depth] * torch_batch))
    gen = torch.Generator().manual_seed(0)
    tor = measure(lambda: add_kinect_noise_torch(batch, gen), 3, warmup=1)
    load_after = os.getloadavg()

    def row(what: str, t: Timing, per: int = 1) -> str:
        return (
            f"| {what} | {t.cpu_median / per:.1f} | {t.wall_median / per:.1f} | {t.wall_min / per:.1f} "
            f"| {t.calls * per} |"
        )

    speedup_cpu = ref.cpu_median / fast.cpu_median
    speedup_wall = ref.wall_median / fast.wall_median
    lines = [
        "## SimKinect depth noise (640x480, one CPU core)",
        "",
        f"Machine: {cpu_model()}, {os.cpu_count()} logical cores; every library pinned to one "
        "thread (OMP / OpenCV / torch); "
        f"Python {platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__}, "
        f"numba {numba.__version__}, torch {torch.__version__}. "
        f"Load average before / after: {load_before[0]:.2f} / {load_after[0]:.2f}: other jobs share "
        "these cores, so wall times are inflated and noisy when it exceeds about 1; the CPU-time "
        "column (this thread's time on the core) is the steadier figure.",
        "",
        "Scene: synthetic tabletop depth (tilted table 0.6 to 1.5 m, four round objects, 10 % "
        f"invalid rows). Fast and reference outputs on it are bit-identical: **{same}**.",
        "",
        "| what | CPU ms / frame (median) | wall ms (median) | wall ms (min) | frames |",
        "| --- | ---: | ---: | ---: | ---: |",
        row("`add_kinect_noise` (fast: numba kernels), `default_rng` (PCG64), between reference frames", fast),
        row("the same, timed alone (caches and allocator warm)", alone),
        row("of which: the mandated draws, 3 x H x W float64 normals, compiled PCG64 + ziggurat", drawn),
        row("of which: the model on pre-drawn noise", model),
        row("the same draws by numpy's `Generator.standard_normal` (identical numbers)", drawn_numpy),
        row("`add_kinect_noise` with an SFC64 generator (numpy draws: no compiled path)", fast_sfc),
        row("vectorised numpy + OpenCV path on pre-drawn noise (cross-check path)", vectorised),
        row("`add_kinect_noise_reference` (sequential loops)", ref),
        row(f"`add_kinect_noise_torch` on CPU, batch {torch_batch}, per frame", tor, per=torch_batch).replace(
            f"| {tor.calls * torch_batch} |", f"| {tor.calls * torch_batch} |"
        ),
        "",
        f"Speed-up fast vs reference: **{speedup_cpu:.0f}x** in CPU time, {speedup_wall:.0f}x in wall time. "
        f"Targets: <= 16 ms per frame ({'met' if fast.cpu_median <= 16 else 'not met'} in CPU time: "
        f"{fast.cpu_median:.1f} ms), >= 100x ({'met' if speedup_cpu >= 100 else 'not met'}). "
        "The speed-up and the targets use the first row (fast frames timed in blocks between the "
        "reference frames, so that both see the same load); the second times them on their own. "
        "The thesis: 16 ms per frame with CUDA, about 2 s for the original sequential code. "
        "The draws are fixed by the bit-exact interface (numpy's float64 ziggurat normals); "
        "`data.simkinect.normals` computes the same numbers from the same PCG64 state, compiled, "
        "and leaves the generator where numpy would.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=40, help="frames timed for the fast version")
    parser.add_argument("--reference-frames", type=int, default=5, help="frames timed for the reference")
    parser.add_argument("--torch-batch", type=int, default=4)
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    section = run(args.repeats, args.reference_frames, args.torch_batch)
    print(section)
    if not args.no_write:
        write_section(RESULTS, section)


if __name__ == "__main__":
    main()
