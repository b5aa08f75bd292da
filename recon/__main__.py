"""``python -m recon``: reconstruct scenes from generated frames and measure the twins.

Examples::

    python -m recon --frames cache/datasets/bench/test/test_00003 --checkpoint model.pt --out out/
    python -m recon --frames cache/datasets/bench/test --oracle --pose-noise 5,0.01,0.05 \\
        --depth noisy --open-set --out out/oracle

``--frames`` is one scene folder or a folder of scene folders. Per scene the twin
``<out>/<scene_id>.json`` (a ``SceneSpec``) and ``<out>/<scene_id>.png`` (original and twin
side by side) are written; with the ground truth ``scene.json`` beside the frames,
``<out>/summary.json`` holds the metrics (scene Chamfer distance in mm, stability).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import statistics
import sys
import time
from pathlib import Path

log = logging.getLogger("recon")

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "recon" / "default.yaml"


def build_parser() -> argparse.ArgumentParser:
    """The options of the command line. Besides these, ``--config`` files and an override of
    any :class:`~recon.reconstruct.ReconConfig` field by its key (``--cover.enabled false``,
    ``--refinement.clearance_m 0.004``) shape the config (:mod:`data.typed_config`); the
    shortcut flags below are overrides too, applied before the dotted ones."""
    from data.typed_config import add_config_arguments

    p = argparse.ArgumentParser(prog="python -m recon", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", help="a scene folder, or a folder of scene folders (required)")
    p.add_argument("--out", help="output folder (required)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--checkpoint", help="pose network checkpoint for posenet.predictor.Predictor")
    src.add_argument("--oracle", action="store_true", help="ground-truth detections from the frame sidecars")
    add_config_arguments(p, default=DEFAULT_CONFIG.relative_to(DEFAULT_CONFIG.parents[2]), what="recon config")
    p.add_argument("--db", default=None, help="object database folder (default: the one the dataset was made with)")
    p.add_argument("--views", default=None, help="top-down | all | comma-separated view ids")
    p.add_argument("--pose-noise", default=None, help="oracle pose noise rot_deg,trans_m,scale_frac (0: none)")
    p.add_argument("--depth", choices=["clean", "noisy"], default=None)
    sets = p.add_mutually_exclusive_group()
    sets.add_argument("--open-set", action="store_true", help="match against train-split models only")
    sets.add_argument("--closed-set", action="store_true", help="match against every model")
    p.add_argument("--no-refine", action="store_true", help="skip the physical refinement (the thesis's pipeline)")
    p.add_argument("--no-recover", action="store_true",
                   help="the twin holds only what the detector found: no recovery of missed objects from the depth, "
                        "no duplicate removal (the thesis's pipeline)")
    p.add_argument("--no-fit", action="store_true",
                   help="keep the matched placements: no fit of position, yaw and size to the observed points and "
                        "the depth's free space (the thesis's pipeline)")
    p.add_argument("--no-cover", action="store_true",
                   help="keep the matched boxes: no growing and shifting of each object to hold its observed "
                        "points above the table (the thesis's pipeline)")
    p.add_argument("--method", choices=["ffb6d", "planes"], default=None)
    p.add_argument("--distance", choices=["one-way", "two-way", "visible"], default=None)
    p.add_argument("--seed", type=int, default=None, help="oracle noise seed")
    p.add_argument("--device", default="cpu", help="device for the predictor")
    p.add_argument("--no-png", action="store_true", help="do not render the comparison pictures")
    p.add_argument("--png-size", default="320x240", help="size of each rendered view, WxH")
    p.add_argument("--no-simulate", action="store_true", help="skip the stability simulation of the metrics")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def shortcut_overrides(args: argparse.Namespace) -> dict:
    """The shortcut flags of a command line as a nested mapping of config overrides."""
    from recon.oracle import PoseNoise

    over: dict = {}
    if args.oracle:
        over["detector"] = "oracle"
    elif args.checkpoint:
        over["detector"] = "predictor"
    if args.views is not None:
        over["views"] = args.views if args.views in ("top-down", "all") else [int(v) for v in args.views.split(",")]
    if args.depth:
        over["depth"] = args.depth
    if args.open_set:
        over["model_set"] = "open"
    if args.closed_set:
        over["model_set"] = "closed"
    if args.no_refine:
        over["refine"] = False
    if args.no_recover:
        over["recovery"] = {"enabled": False, "dedupe": False}
    if args.no_fit:
        over["fit"] = {"enabled": False}
    if args.no_cover:
        over["cover"] = {"enabled": False}
    if args.method:
        over["method"] = args.method
    if args.distance:
        over["matching"] = {"distance": args.distance}
    oracle: dict = {}
    if args.pose_noise is not None:
        noise = PoseNoise.parse(args.pose_noise)
        oracle["noise"] = None if noise is None else dataclasses.asdict(noise)
    if args.seed is not None:
        oracle["seed"] = args.seed
    if oracle:
        over["oracle"] = oracle
    return over


def parse_command_line(argv: list[str] | None = None):
    """(namespace, :class:`~recon.reconstruct.ReconConfig`) of a command line; ``--print_config``
    prints the config and exits, a bad key or value exits 2 naming it."""
    from data.typed_config import parse_config
    from recon.reconstruct import ReconConfig

    parser = build_parser()
    args, cfg = parse_config(parser, ReconConfig, argv, default=DEFAULT_CONFIG, what="recon config",
                             extra=shortcut_overrides)
    missing = [flag for flag, value in (("--frames", args.frames), ("--out", args.out)) if not value]
    if not (args.checkpoint or args.oracle):
        missing.append("one of --checkpoint, --oracle")
    if missing:
        parser.error(f"the following arguments are required: {', '.join(missing)}")
    return args, cfg


def find_database(frames: Path, explicit: str | None):
    """The object database: ``--db``, else the one the dataset above ``frames`` was made
    with (``dataset.json``). Opened read-only: a missing database is an error, never built."""
    from data.objects.database import ObjectDatabase

    if explicit:
        return ObjectDatabase.open(explicit)
    for d in [frames, *frames.resolve().parents]:
        meta = d / "dataset.json"
        if meta.is_file():
            from data.config import DatasetConfig, from_dict
            from data.jsonio import read_json
            from data.paths import object_db_root

            cfg = from_dict(DatasetConfig, read_json(meta, "the generated dataset's config")["config"], str(meta))
            oc = cfg.objects  # the folder data.generate.open_object_db chose for this config
            return ObjectDatabase.open(object_db_root(oc.root, seed=cfg.seed, counts_scale=oc.counts_scale,
                                                      shapenet=bool(oc.shapenet)))
    raise FileNotFoundError(f"no dataset.json in or above {frames}; pass --db <object database folder>")


def summarise(records: list[dict]) -> dict:
    """Aggregate figures over scenes with metrics (an empty twin has no Chamfer distance:
    it is counted in ``empty_twins``, not averaged)."""
    scored = [r for r in records if r.get("scene_chamfer_mm") is not None]
    cds = [r["scene_chamfer_mm"] for r in scored]
    sim = [r for r in scored if r.get("unstable") is not None]
    return {
        "scenes": len(records), "scenes_with_ground_truth": len(scored),
        "scene_chamfer_mm_mean": statistics.fmean(cds) if cds else None,
        "scene_chamfer_mm_median": statistics.median(cds) if cds else None,
        "unstable_scenes": sum(bool(r["unstable"]) for r in sim) if sim else None,
        "simulated_scenes": len(sim),
        "empty_twins": sum(r.get("objects") == 0 for r in records),
        "failed_scenes": sum("error" in r for r in records),
        "chamfer": "mean of the two directed mean nearest-neighbour distances, not squared, millimetres",
    }


def main(argv: list[str] | None = None) -> int:
    args, cfg = parse_command_line(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    from data.atomic import write_json_atomic
    from recon.metrics import evaluate_twin
    from recon.reconstruct import load_ground_truth, reconstruct_scene, scene_folders

    try:
        frames_root = Path(args.frames)
        folders = scene_folders(frames_root)
        db = find_database(frames_root, args.db)
        width, height = (int(v) for v in args.png_size.lower().split("x"))
        predictor = None
        if cfg.detector == "predictor":
            from posenet.predictor import Predictor  # imported only here: oracle mode works without it

            predictor = Predictor.from_checkpoint(args.checkpoint, device=args.device)
    except (ValueError, FileNotFoundError) as e:  # IncompatibleBundleError is a ValueError too
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records = []
    for folder in folders:
        t0 = time.perf_counter()
        try:
            result = reconstruct_scene(folder, db, cfg, predictor=predictor)
        except (ValueError, FileNotFoundError) as e:
            log.error("%s: %s", folder, e)
            records.append({"folder": str(folder), "error": str(e)})
            continue
        spec = result.spec
        spec.save(out / f"{spec.scene_id}.json")
        gt = load_ground_truth(folder)
        rec = {"scene_id": spec.scene_id, "folder": str(folder), "objects": len(spec.objects),
               "skipped": result.skipped, "timings": result.timings}
        if gt is not None:
            m = evaluate_twin(gt, spec, db, simulate=not args.no_simulate)
            stab = None if m.stability is None else m.stability.to_json()
            rec.update({"objects_original": len(gt.objects), "scene_chamfer_mm": m.scene.to_json()["chamfer_mm"],
                        "per_object": m.objects, "unstable": None if stab is None else stab["unstable"],
                        "stability": stab})
        line = f"{spec.scene_id}: {len(spec.objects)} objects"
        if rec.get("scene_chamfer_mm") is not None:
            line += f", scene CD {rec['scene_chamfer_mm']:.2f} mm, {'unstable' if rec.get('unstable') else 'stable'}"
        print(line, file=sys.stderr)
        if not args.no_png:
            from recon.visualize import save_comparison

            save_comparison(out / f"{spec.scene_id}.png", spec, db, gt, width, height)
        rec["seconds"] = time.perf_counter() - t0
        records.append(rec)
    summary = {"config": cfg.to_dict(), "summary": summarise(records), "scenes": records}
    write_json_atomic(out / "summary.json", summary)
    print(json.dumps(summary["summary"]))
    return 0 if all("error" not in r for r in records) else 1


if __name__ == "__main__":
    sys.exit(main())
