"""``python -m data generate``: objects -> scenes -> views -> frames.

Output layout (NOCS CAMERA-like, one folder per scene)::

    <out>/dataset.json                      the config this folder was generated with
    <out>/<set>/<set>_<k:05d>/scene.json    the SceneSpec
    <out>/<set>/<set>_<k:05d>/<view:04d>_*  the frames (see data.nocs_format)

Resumable: a scene whose ``scene.json`` exists is not resampled, a frame whose sidecar
exists is not rendered again, and every file is written under a temporary name then
renamed, so a run killed at any point (even SIGKILL) and restarted produces the same bytes
as an uninterrupted one. ``--shard i/n`` takes every n-th scene (SLURM array jobs).
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from data.atomic import remove_stale_temporaries, write_json_atomic
from data.config import DatasetConfig
from data.jsonio import read_json
from data.nocs_format import is_frame_complete, write_frame
from data.paths import object_db_root
from data.scene_spec import SceneSpec
from data.scenes import SceneSampler, set_code
from data.typed_config import add_config_arguments, dump_yaml
from data.viewpoints import camera_poses

log = logging.getLogger(__name__)


@dataclass
class GenerationSummary:
    """What one run did: scenes sampled / reused, frames rendered / skipped, seconds."""

    scenes_sampled: int = 0
    scenes_reused: int = 0
    frames_rendered: int = 0
    frames_skipped: int = 0
    seconds: float = 0.0
    stage_seconds: dict[str, float] = field(default_factory=dict)

    @property
    def frames_per_second(self) -> float:
        return self.frames_rendered / self.seconds if self.seconds > 0 else 0.0


def parse_shard(text: str) -> tuple[int, int]:
    """``"i/n"`` -> (i, n) with 0 <= i < n."""
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard must look like i/n (e.g. 0/4), got {text!r}") from None
    if not 0 <= i < n:
        raise ValueError(f"--shard {text}: need 0 <= i < n")
    return i, n


def open_object_db(cfg: DatasetConfig, progress: bool = True, build: bool = False):
    """The configured object database; the default location (``objects.root`` unset) is
    built on first use.

    An explicit ``objects.root`` that already holds a database is opened as it is, never
    rebuilt (it may be a ShapeNet import or a database of other counts). One that holds no
    database is an error (a mistyped path must not silently become a new database) unless
    ``build`` (``--build-objects``) asks to build it there.
    """
    from data.objects.database import THESIS_COUNTS, ObjectDatabase, scale_counts

    oc = cfg.objects
    if oc.root and (Path(oc.root) / "index.json").exists():
        return ObjectDatabase.open(oc.root)
    if oc.root and not build:
        raise FileNotFoundError(f"objects.root {oc.root} holds no object database (no index.json); fix the path, "
                                f"or pass --build-objects to build one there")
    root = object_db_root(oc.root, seed=cfg.seed, counts_scale=oc.counts_scale, shapenet=bool(oc.shapenet))
    if oc.shapenet:
        if (root / "index.json").exists():
            return ObjectDatabase.open(root)
        from data.objects.shapenet import import_shapenet

        return import_shapenet(oc.shapenet, root, seed=cfg.seed)
    counts = THESIS_COUNTS if oc.counts_scale == 1.0 else scale_counts(THESIS_COUNTS, oc.counts_scale)
    return ObjectDatabase.ensure(root, seed=cfg.seed, counts=counts, progress=progress)


def _check_dataset_config(out: Path, cfg: DatasetConfig) -> None:
    """Refuse to mix two configs in one output folder (that would corrupt a resume)."""
    path = out / "dataset.json"
    want = json.loads(json.dumps(cfg.to_dict(), default=str))
    if path.exists():
        have = read_json(path, "the generated dataset's config").get("config")
        if have != want:
            diff = sorted(k for k in set(have or {}) | set(want) if (have or {}).get(k) != want.get(k))
            raise ValueError(f"{out} was generated with a different config (differs in {diff}); use another --out")
    else:
        write_json_atomic(path, {"config": want, "format": "tabletop-twin/nocs-sapien-v1"})


def generate(cfg: DatasetConfig, out: str | Path, shard: tuple[int, int] = (0, 1), progress: bool = True,
             sets: list[str] | None = None, render: bool = True, build_objects: bool = False) -> GenerationSummary:
    """Generate (or resume) a dataset into ``out``; returns what was done.

    ``render=False`` samples (or loads) the scene specs only; ``build_objects`` as
    :func:`open_object_db`'s ``build``. A resume first removes the temporaries that killed
    writers left (:func:`~data.atomic.remove_stale_temporaries`)."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    removed = remove_stale_temporaries(out)
    if removed:
        log.info("removed %d temporaries of interrupted writes under %s", len(removed), out)
    _check_dataset_config(out, cfg)
    t0 = time.perf_counter()
    summary = GenerationSummary()
    db = open_object_db(cfg, progress, build=build_objects)
    summary.stage_seconds["objects"] = time.perf_counter() - t0
    sampler = SceneSampler(db, cfg.sampler, cfg.physics)
    poses = camera_poses(cfg.viewpoints)
    i_shard, n_shard = shard
    work = [(name, k) for name, sc in cfg.sets.items() if sets is None or name in sets
            for k in range(sc.count) if k % n_shard == i_shard]

    # Stage 1: scene specs (cheap next to rendering, but each costs a stability simulation).
    t1 = time.perf_counter()
    specs: dict[tuple[str, int], SceneSpec] = {}
    for name, k in tqdm(work, desc="scenes", disable=not progress, unit="scene"):
        path = out / name / f"{name}_{k:05d}" / "scene.json"
        if path.exists():
            specs[(name, k)] = SceneSpec.load(path)
            summary.scenes_reused += 1
        else:
            spec = sampler.sample_set(name, k, cfg.seed, cfg.sets[name].models)  # type: ignore[arg-type]
            spec.save(path)
            specs[(name, k)] = spec
            summary.scenes_sampled += 1
    summary.stage_seconds["scenes"] = time.perf_counter() - t1
    if not render:
        summary.seconds = time.perf_counter() - t0
        return summary

    # Stage 2: frames.
    t2 = time.perf_counter()
    jobs = []
    for (name, k), spec in specs.items():
        folder = out / name / spec.scene_id
        views = cfg.sets[name].view_indices(len(poses))
        todo = [v for v in views if not is_frame_complete(folder, f"{v:04d}")]
        summary.frames_skipped += len(views) - len(todo)
        if todo:
            jobs.append((name, k, spec, folder, todo))
    total = sum(len(j[4]) for j in jobs)
    with tqdm(total=total, desc="frames", disable=not progress, unit="frame") as bar:
        for name, k, spec, folder, todo in jobs:
            render_scene_views(cfg, db, spec, folder, todo, poses, set_code(name), k, bar)
            summary.frames_rendered += len(todo)
    summary.stage_seconds["frames"] = time.perf_counter() - t2
    summary.seconds = time.perf_counter() - t0
    return summary


def render_scene_views(cfg: DatasetConfig, db, spec: SceneSpec, folder: Path, views: list[int],
                       poses: np.ndarray, code: int, scene_index: int, bar=None) -> None:
    """Render, add noise to, and write the given views of one scene."""
    from data.render import SceneRenderer

    renderer = SceneRenderer(spec, db, cfg.render, cfg.physics)
    try:
        for v in views:
            frame = renderer.render_frame(poses[v], f"{v:04d}", info={"view": v, "set_code": code})
            if cfg.noise.enabled:
                from data.simkinect import add_kinect_noise

                rng = np.random.default_rng([cfg.seed, code, scene_index, v])
                fb = float(frame.intrinsics[0, 0]) * cfg.noise.baseline_m
                frame.depth_noisy = add_kinect_noise(frame.depth, rng, focal_baseline=fb)
            write_frame(folder, frame.frame_id, frame, png_compression=cfg.png_compression)
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(spec.scene_id)
    finally:
        del renderer
        gc.collect()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, what="dataset config")
    parser.add_argument("--out", help="output folder (resumed if it exists; required)")
    parser.add_argument("--shard", default="0/1", help="i/n: generate every n-th scene starting at i")
    parser.add_argument("--sets", default=None, help="comma-separated scene sets to generate (default: all)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--scenes-only", action="store_true", help="sample the scene specs, render nothing")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes rendering in parallel (each takes every n-th scene of this shard)")
    parser.add_argument("--build-objects", action="store_true",
                        help="build the object database at objects.root if none is there (the default location "
                             "is always built on first use)")


def run_parallel(args: argparse.Namespace, cfg: DatasetConfig) -> GenerationSummary:
    """Sample the scenes once, then render with ``args.workers`` shard processes; the
    parent shows one progress bar by counting finished frames."""
    from tqdm import tqdm

    sets = args.sets.split(",") if args.sets else None
    i_shard, n_shard = parse_shard(args.shard)
    t0 = time.perf_counter()
    summary = generate(cfg, args.out, (i_shard, n_shard), progress=not args.no_progress, sets=sets, render=False,
                       build_objects=args.build_objects)
    out = Path(args.out)
    n_views = len(camera_poses(cfg.viewpoints))
    expected = sum(len(sc.view_indices(n_views)) for name, sc in cfg.sets.items() if sets is None or name in sets
                   for k in range(sc.count) if k % n_shard == i_shard)

    def done() -> int:
        return sum(1 for _ in out.rglob("*_meta.json"))

    before = done()
    # The workers read the very config this process resolved (files and command-line
    # overrides), from a temporary file outside the dataset.
    with tempfile.TemporaryDirectory(prefix="generate-config-") as tmp:
        resolved = Path(tmp) / "dataset_config.yaml"
        resolved.write_text(dump_yaml(cfg))
        procs = []
        for w in range(args.workers):
            # worker w of shard i/n renders scenes k with k % (n * workers) == i + n * w
            shard = f"{i_shard + n_shard * w}/{n_shard * args.workers}"
            cmd = [sys.executable, "-m", "data", "generate", "--config", str(resolved), "--out", str(out),
                   "--shard", shard, "--no-progress"] + (["--sets", args.sets] if args.sets else [])
            procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL))
        with tqdm(total=expected, initial=before, desc="frames", disable=args.no_progress, unit="frame") as bar:
            while any(p.poll() is None for p in procs):
                time.sleep(1.0)
                bar.update(done() - bar.n)
            bar.update(done() - bar.n)
    failed = [p.args[-1] for p in procs if p.returncode != 0]
    if failed:
        raise RuntimeError(f"generation workers failed: {failed}; rerun the same command to resume")
    summary.frames_rendered = done() - before
    summary.frames_skipped = before
    summary.seconds = time.perf_counter() - t0
    return summary


def run(args: argparse.Namespace, cfg: DatasetConfig) -> int:
    """``python -m data generate`` with its parsed arguments and its config (``--config``
    files and overrides, :mod:`data.typed_config`)."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if not args.out:
        raise ValueError("--out is required (the dataset folder)")
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.workers > 1 and not args.scenes_only:
        summary = run_parallel(args, cfg)
    else:
        summary = generate(cfg, args.out, parse_shard(args.shard), progress=not args.no_progress,
                           sets=args.sets.split(",") if args.sets else None, render=not args.scenes_only,
                           build_objects=args.build_objects)
    print(json.dumps({"out": str(args.out), **summary.__dict__, "frames_per_second": summary.frames_per_second}),
          file=sys.stdout)
    return 0
