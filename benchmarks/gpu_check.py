"""GPU readiness check: the figures that say whether one CUDA GPU runs this project well.

    python -m benchmarks.gpu_check                 # one CUDA GPU; writes benchmarks/results/gpu/
    python -m benchmarks.gpu_check --dry-run       # CPU, tiny sizes, under a minute; writes a temp folder
    scripts/gpu_check.sh [--dry-run] [--out DIR]   # the same through the venv

Measures, on ``cuda:0`` (about 3-5 minutes on an H100 class GPU, well inside 8):

* ``train_samples_per_s_bf16`` / ``train_samples_per_s_fp32``: ``Trainer.fit`` steps of
  :class:`posenet.module.PoseModule` (forward, FFB6D loss, backward, Adam + CyclicLR) at the
  full size (``FFB6DConfig.full()``: ResNet-34 + PSP, RandLA-Net 32/64/128/256, 640x480,
  12800 points), FFB6D's batch of 3, precision ``bf16-mixed`` and ``32-true``, on synthetic
  box scenes in the data module's batch format (data loading excluded), after a warm-up step;
* ``predict_fps`` / ``predict_fps_dense``: :meth:`posenet.Predictor.predict` end to end from a
  640x480 uint8 RGB image, float depth and intrinsics (resize, back-projection, normals,
  point sample, network, voting, box fit, detections), without / with the dense instance
  points; random weights whose offset heads vote an 8 cm box around every point (as
  ``benchmarks.bench_posenet``), so that clustering, corner voting and the box fit all run;
* ``voting_ms``: :func:`posenet.voting.vote_poses` alone on one full-size frame, on
  ground-truth votes plus 5 mm noise (what a well-trained network gives);
* ``render_fps``: :meth:`data.render.SceneRenderer.render_view` of a procedural tabletop at
  640x480 (SAPIEN picture, read back, depth / instance labels), cycling over the dataset's
  viewpoints. SAPIEN picks its Vulkan device itself: ``render_device`` records SAPIEN's device
  summary and ``render_on_gpu`` whether that was a GPU (not Mesa's CPU lavapipe);
* ``simkinect_torch_ms_per_frame``: :func:`data.simkinect.add_kinect_noise_torch` (the batched
  torch SimKinect, torch's own draws) on a batch of 8 tabletop-like 640x480 depth images on
  the device, per frame.

Writes ``gpu_check.json`` (every figure, its settings, the device, timings of each part) and
``gpu_check.md`` (a short Markdown section) into ``--out``. ``--dry-run`` runs every part on
the CPU at a tiny size with a few iterations, to test the script without a GPU: its files
say ``"dry_run": true`` and that its figures are not GPU figures, and they never go into
``benchmarks/results/gpu/`` (a temporary folder unless ``--out`` names another).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: spinning OpenMP threads on shared cores

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import torch  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "gpu"
FIGURES = (
    "train_samples_per_s_bf16",
    "train_samples_per_s_fp32",
    "predict_fps",
    "predict_fps_dense",
    "voting_ms",
    "render_fps",
    "simkinect_torch_ms_per_frame",
)
DRY_RUN_NOTE = ("DRY RUN on the CPU at tiny sizes with a few iterations: these figures test the script only; "
                "they are NOT GPU figures")


@dataclass(frozen=True)
class Sizes:
    """What each part measures (the full run's sizes, or the dry run's tiny ones)."""

    network: str  # "full" | "tiny" (FFB6DConfig.full() / FFB6DConfig.tiny() at image_w x image_h)
    image_w: int
    image_h: int
    n_points: int
    train_batch: int
    train_steps: int
    predict_iters: int
    vote_iters: int
    render_w: int
    render_h: int
    render_frames: int
    kinect_batch: int
    kinect_iters: int

    @classmethod
    def full(cls) -> Sizes:
        return cls("full", 640, 480, 12800, train_batch=3, train_steps=20, predict_iters=30, vote_iters=20,
                   render_w=640, render_h=480, render_frames=60, kinect_batch=8, kinect_iters=10)

    @classmethod
    def dry(cls) -> Sizes:
        return cls("tiny", 64, 48, 1024, train_batch=2, train_steps=1, predict_iters=2, vote_iters=2,
                   render_w=64, render_h=48, render_frames=3, kinect_batch=2, kinect_iters=2)

    def network_config(self):
        from posenet.network import FFB6DConfig

        make = FFB6DConfig.full if self.network == "full" else FFB6DConfig.tiny
        return make(image_width=self.image_w, image_height=self.image_h, n_points=self.n_points)


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn: Callable[[], object], iterations: int, device: torch.device, warmup: int = 1) -> float:
    """Median wall seconds per call of ``fn`` (after ``warmup`` calls), synchronised with the device."""
    for _ in range(warmup):
        fn()
    sync(device)
    times = []
    for _ in range(iterations):
        t0 = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def device_info(device: torch.device, dry_run: bool) -> dict[str, Any]:
    from benchmarks.harness import cpu_model

    info: dict[str, Any] = {
        "type": device.type,
        "name": torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU: {cpu_model()}",
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "cpu": cpu_model(),
        "cpu_cores": os.cpu_count(),
        "python": platform.python_version(),
        "torch_threads": torch.get_num_threads(),
    }
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        info["memory_gib"] = round(props.total_memory / 2**30, 1)
        info["capability"] = f"{props.major}.{props.minor}"
    return info


# ----------------------------------------------------------------------------- the parts


def measure_training(sizes: Sizes, device: torch.device) -> dict[str, Any]:
    """PoseModule training samples/s at bf16-mixed and 32-true (``Trainer.fit`` steps)."""
    from benchmarks.bench_posenet import train_throughput

    cfg = sizes.network_config()
    dev = "cuda" if device.type == "cuda" else "cpu"
    out: dict[str, Any] = {}
    for key, precision in (("train_samples_per_s_bf16", "bf16-mixed"), ("train_samples_per_s_fp32", "32-true")):
        out[key] = train_throughput(cfg, sizes.train_batch, sizes.train_steps, dev, precision)
        if device.type == "cuda":
            out[key.replace("samples_per_s", "peak_memory_gib")] = round(torch.cuda.max_memory_allocated(device) / 2**30, 2)
            torch.cuda.reset_peak_memory_stats(device)
            torch.cuda.empty_cache()
    out["settings"] = {"network": f"FFB6DConfig.{sizes.network}()", "image": f"{cfg.image_width}x{cfg.image_height}",
                       "points": cfg.n_points, "batch": sizes.train_batch, "timed_steps": sizes.train_steps}
    return out


def measure_inference(sizes: Sizes, device: torch.device) -> dict[str, Any]:
    """Predictor.predict frames/s (sparse and dense) and vote_poses ms on one frame."""
    from benchmarks.bench_posenet import box_voting_network, inference_fps, synthetic_frames
    from data.sampling import InputConfig
    from posenet.network.synthetic import synthetic_box_batch
    from posenet.predictor import Predictor
    from posenet.voting import VotingConfig, vote_poses

    cfg = sizes.network_config()
    dev = "cuda" if device.type == "cuda" else "cpu"
    inputs = InputConfig(image_size=(cfg.image_width, cfg.image_height), n_points=cfg.n_points)
    pred = Predictor(box_voting_network(cfg), inputs, VotingConfig(), device=dev)
    frames = synthetic_frames(3, width=sizes.image_w, height=sizes.image_h)
    fps, detections = inference_fps(pred, frames, sizes.predict_iters, False, dev)
    fps_dense, _ = inference_fps(pred, frames, sizes.predict_iters, True, dev)

    # Voting alone, on ground-truth votes plus 5 mm noise of one frame.
    batch = synthetic_box_batch(1, cfg.image_height, cfg.image_width, cfg.n_points, n_objects=5, seed=2)
    g = torch.Generator().manual_seed(0)
    outputs = {
        "seg_logits": torch.nn.functional.one_hot(batch["labels"], cfg.num_classes).permute(0, 2, 1).float() * 6.0,
        "ctr_offsets": batch["ctr_offsets"] + 0.005 * torch.randn(batch["ctr_offsets"].shape, generator=g),
        "kp_offsets": batch["kp_offsets"] + 0.005 * torch.randn(batch["kp_offsets"].shape, generator=g),
    }
    outputs = {k: v.to(device) for k, v in outputs.items()}
    cloud = batch["cloud"].to(device)
    voted = vote_poses(outputs, cloud, VotingConfig())
    vote_s = timed(lambda: vote_poses(outputs, cloud, VotingConfig()), sizes.vote_iters, device)
    return {
        "predict_fps": fps,
        "predict_fps_dense": fps_dense,
        "predict_detections_per_frame": detections,
        "voting_ms": 1000.0 * vote_s,
        "voting_instances": len(voted[0]),
        "settings": {"network": f"FFB6DConfig.{sizes.network}()", "frame": f"{sizes.image_w}x{sizes.image_h}",
                     "points": cfg.n_points, "timed_frames": sizes.predict_iters, "vote_calls": sizes.vote_iters,
                     "weights": "random, box-voting heads", "voting_input": "ground-truth votes + 5 mm noise, 5 boxes"},
    }


def measure_render(sizes: Sizes, workdir: Path) -> dict[str, Any]:
    """SceneRenderer.render_view frames/s of a procedural tabletop (SAPIEN picks the device)."""
    from data.objects.database import ObjectDatabase
    from data.render import RenderConfig, SceneRenderer
    from data.scenes import SamplerConfig, SceneSampler
    from data.viewpoints import camera_poses

    t0 = time.perf_counter()
    counts = {"bottle": (1, 0), "bowl": (1, 0), "can": (1, 0), "mug": (1, 0)}
    db = ObjectDatabase.build_procedural(workdir / "objects" / "procedural-gpu-check", seed=0, counts=counts,
                                         progress=False)
    spec = SceneSampler(db, SamplerConfig(min_objects=3, max_objects=4)).sample_set("gpu_check", 0, seed=0,
                                                                                   models="all")
    renderer = SceneRenderer(spec, db, RenderConfig(width=sizes.render_w, height=sizes.render_h))
    setup_s = time.perf_counter() - t0
    import sapien

    summary = str(sapien.render.get_device_summary()).strip()
    poses = camera_poses()
    renderer.render_view(poses[0])  # warm-up: pipelines, textures, shadow maps
    t = time.perf_counter()
    pixels = 0
    for i in range(sizes.render_frames):
        view = renderer.render_view(poses[i % len(poses)])
        pixels += int((view.instance_mask > 0).sum())
    fps = sizes.render_frames / (time.perf_counter() - t)
    cpu_renderer = any(s in summary.lower() for s in ("llvmpipe", "lavapipe"))
    return {
        "render_fps": fps,
        "render_object_pixels_per_frame": pixels / sizes.render_frames,
        "render_device": summary,
        "render_on_gpu": not cpu_renderer and "nvidia" in summary.lower(),
        "vk_icd_filenames": os.environ.get("VK_ICD_FILENAMES"),
        "settings": {"image": f"{sizes.render_w}x{sizes.render_h}", "frames": sizes.render_frames,
                     "objects": len(spec.objects), "scene_setup_s": round(setup_s, 2),
                     "includes": "update_render, take_picture, Color/Position/Segmentation read back, labels"},
    }


def measure_simkinect(sizes: Sizes, device: torch.device) -> dict[str, Any]:
    """add_kinect_noise_torch ms per frame on a batch of tabletop-like depth images."""
    from data.simkinect.torch_noise import add_kinect_noise_torch
    from posenet.network.synthetic import synthetic_box_batch

    depths = [synthetic_box_batch(1, sizes.image_h, sizes.image_w, 64, n_objects=6, seed=100 + s)["xyz_map"][0, 2]
              for s in range(sizes.kinect_batch)]
    batch = torch.stack(depths).float().to(device)
    gen = torch.Generator(device=device).manual_seed(0)
    noisy = add_kinect_noise_torch(batch, gen)
    valid = float((noisy > 0).float().mean())
    s = timed(lambda: add_kinect_noise_torch(batch, gen), sizes.kinect_iters, device)
    return {
        "simkinect_torch_ms_per_frame": 1000.0 * s / sizes.kinect_batch,
        "simkinect_valid_fraction": valid,
        "settings": {"function": "data.simkinect.add_kinect_noise_torch", "image": f"{sizes.image_w}x{sizes.image_h}",
                     "batch": sizes.kinect_batch, "timed_calls": sizes.kinect_iters,
                     "depth": "synthetic box scenes (posenet.network.synthetic)"},
    }


# ----------------------------------------------------------------------------- the run


def run(dry_run: bool, workdir: Path, budget_s: float = 420.0) -> dict[str, Any]:
    """Every part; a part that fails is recorded with its error and the others still run, and
    parts that would start after ``budget_s`` seconds are skipped (recorded as errors)."""
    device = torch.device("cpu") if dry_run else torch.device("cuda", 0)
    sizes = Sizes.dry() if dry_run else Sizes.full()
    if device.type == "cuda":
        torch.cuda.set_device(device)
    t_start = time.perf_counter()
    report: dict[str, Any] = {
        "dry_run": dry_run,
        "gpu_figures": not dry_run,
        "note": DRY_RUN_NOTE if dry_run else f"GPU figures, measured on {torch.cuda.get_device_name(device)}",
        "device": device_info(device, dry_run),
        "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
        "figures": {},
        "details": {},
        "settings": {},
        "wall_s": {},
        "errors": {},
    }
    parts = [
        ("training", lambda: measure_training(sizes, device)),
        ("inference", lambda: measure_inference(sizes, device)),
        ("render", lambda: measure_render(sizes, workdir)),
        ("simkinect", lambda: measure_simkinect(sizes, device)),
    ]
    for name, part in parts:
        t = time.perf_counter()
        if t - t_start > budget_s:
            report["errors"][name] = f"skipped: {t - t_start:.0f} s used of the {budget_s:.0f} s budget"
            continue
        print(f"[gpu_check] {name} ...", file=sys.stderr, flush=True)
        try:
            result = part()
        except Exception as e:  # noqa: BLE001 - one broken part must not hide the others' figures
            report["errors"][name] = f"{type(e).__name__}: {e}"
            traceback.print_exc()
            result = {}
        report["wall_s"][name] = round(time.perf_counter() - t, 2)
        report["settings"][name] = result.pop("settings", None)
        for key, value in result.items():
            (report["figures"] if key in FIGURES else report["details"])[key] = value
        print(f"[gpu_check] {name}: {report['wall_s'][name]} s", file=sys.stderr, flush=True)
    for key in FIGURES:
        report["figures"].setdefault(key, None)
    report["wall_s"]["total"] = round(time.perf_counter() - t_start, 2)
    report["complete"] = all(isinstance(v, float | int) and math.isfinite(v) for v in report["figures"].values())
    return report


def markdown(report: dict[str, Any]) -> str:
    f, d, dev = report["figures"], report["details"], report["device"]

    def num(v: Any, digits: int = 1) -> str:
        return "n/a" if v is None else f"{v:.{digits}f}"

    train = report["settings"].get("training") or {}
    inf = report["settings"].get("inference") or {}
    ren = report["settings"].get("render") or {}
    kin = report["settings"].get("simkinect") or {}
    head = "## GPU readiness (`scripts/gpu_check.sh`)"
    lines = [head, ""]
    if report["dry_run"]:
        lines += [f"**{DRY_RUN_NOTE}.**", ""]
    lines += [
        f"Device: {dev['name']}; torch {dev['torch']} (CUDA {dev['cuda']}); CPU {dev['cpu']}, {dev['cpu_cores']} cores; "
        f"{report['date_utc']} UTC; {report['wall_s']['total']:.0f} s in all.",
        "",
        "| figure | value | measured on |",
        "|---|---:|---|",
        f"| training, bf16-mixed | {num(f['train_samples_per_s_bf16'], 2)} samples/s | {train.get('network')}, "
        f"{train.get('image')}, {train.get('points')} points, batch {train.get('batch')} |",
        f"| training, fp32 | {num(f['train_samples_per_s_fp32'], 2)} samples/s | same |",
        f"| `Predictor.predict` end to end | {num(f['predict_fps'])} frames/s | {inf.get('frame')} frames, "
        f"{inf.get('points')} points, {inf.get('weights')} |",
        f"| `Predictor.predict`, dense points | {num(f['predict_fps_dense'])} frames/s | same |",
        f"| voting (`vote_poses`) | {num(f['voting_ms'])} ms | {inf.get('voting_input')} |",
        f"| SAPIEN render (`SceneRenderer.render_view`) | {num(f['render_fps'])} frames/s | {ren.get('image')}, "
        f"{'GPU' if d.get('render_on_gpu') else 'NOT a GPU'} Vulkan device |",
        f"| SimKinect torch (`add_kinect_noise_torch`) | {num(f['simkinect_torch_ms_per_frame'], 2)} ms/frame | "
        f"{kin.get('image')}, batch {kin.get('batch')} |",
        "",
        "Training = `Trainer.fit` steps of `PoseModule` on synthetic batches after a warm-up step (data loading "
        "excluded); inference = `prepare_inputs`, network, voting and detections from a uint8 RGB image and float "
        "depth. Raw figures and settings: `gpu_check.json`.",
    ]
    if d.get("render_device"):
        lines += ["", f"SAPIEN render device: {' '.join(str(d['render_device']).split())}"]
    if report["errors"]:
        lines += ["", "Failed parts: " + "; ".join(f"{k}: {v}" for k, v in report["errors"].items())]
    return "\n".join(lines) + "\n"


def write(report: dict[str, Any], out: Path) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    js, md = out / "gpu_check.json", out / "gpu_check.md"
    js.write_text(json.dumps(report, indent=2, default=str) + "\n")
    md.write_text(markdown(report))
    return js, md


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dry-run", action="store_true", help="CPU, tiny sizes, a few iterations (tests the script)")
    ap.add_argument("--out", type=Path, default=None,
                    help=f"folder for gpu_check.json / .md (default {RESULTS.relative_to(REPO)}; a temp folder "
                         "with --dry-run)")
    ap.add_argument("--budget-s", type=float, default=None,
                    help="skip the parts that would start after this many seconds (default 420 on the GPU, so "
                         "that the whole check stays under 8 minutes; none with --dry-run)")
    args = ap.parse_args(argv)
    if args.dry_run:
        out = args.out or Path(tempfile.mkdtemp(prefix="gpu_check_dry_"))
        if out.resolve() == RESULTS.resolve() or RESULTS.resolve() in out.resolve().parents:
            print(f"error: dry-run figures are not GPU figures; not writing them into {RESULTS}", file=sys.stderr)
            return 2
    else:
        if not torch.cuda.is_available():
            print(f"error: torch {torch.__version__} sees no CUDA device (torch.version.cuda = {torch.version.cuda}; "
                  "scripts/setup.sh installs the CPU build of torch: a GPU machine needs a CUDA build of the same "
                  "version in .venv). Use --dry-run to test the script on a CPU.", file=sys.stderr)
            return 2
        out = args.out or RESULTS
    with tempfile.TemporaryDirectory(prefix="gpu_check_work_") as work:
        budget = args.budget_s if args.budget_s is not None else (math.inf if args.dry_run else 420.0)
        report = run(args.dry_run, Path(work), budget)
    js, md = write(report, out)
    print(markdown(report))
    print(f"[gpu_check] wrote {js} and {md}", file=sys.stderr)
    return 0 if report["complete"] and not report["errors"] else 1


if __name__ == "__main__":
    sys.exit(main())
