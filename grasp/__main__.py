"""``python -m grasp``: the grasping stage's command line.

Subcommands:
  assets     prepare the cleaned Panda URDF, convex collision meshes and SRDF under the
             cache folder (idempotent; ``scripts/setup.sh`` runs it)
  benchmark  grasp every object of every scene once with a method (oracle, recon,
             antipodal, cgn, explore); resumable, writes attempts.jsonl, summary.md and
             summary.json
"""

from __future__ import annotations

import argparse
import sys

from data.typed_config import (
    add_config_arguments,
    config_fields,
    config_from_args,
    own_options,
    split_overrides,
)
from grasp.config import METHODS, NOISY_METHODS

DEFAULT_CONFIG = "configs/grasp/default.yaml"


def _add_assets(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")
    parser.add_argument("--cache-root", default=None,
                        help="folder for the robot assets (default: <cache>/robot)")
    parser.add_argument("--regenerate-srdf", action="store_true",
                        help="re-run MPlib's collision sampler (minutes) and rewrite the shipped "
                             "grasp/assets/panda.srdf; for maintainers after a pybullet update")


def _run_assets(args: argparse.Namespace) -> int:
    from grasp.panda_assets import PandaAssets, regenerate_shipped_srdf

    if args.regenerate_srdf:
        path = regenerate_shipped_srdf(verbose=not args.quiet)
        if not args.quiet:
            print(f"wrote {path}")
    assets = PandaAssets.ensure(cache_root=args.cache_root, verbose=not args.quiet)
    if not args.quiet:
        print(f"urdf: {assets.urdf}\nsrdf: {assets.srdf}")
    return 0


def _add_benchmark(parser: argparse.ArgumentParser) -> None:
    from grasp.antipodal import COST_VARIANTS

    add_config_arguments(parser, default=DEFAULT_CONFIG, what="grasp config")
    parser.add_argument("--method", required=True, choices=METHODS)
    parser.add_argument("--scenes",
                        help="folder (its grasp/*/scene.json, */scene.json or *.json) or glob of SceneSpec files "
                             "(required)")
    parser.add_argument("--twins", default=None,
                        help="folder of reconstructed specs <scene_id>.json or <scene_id>/scene.json (recon)")
    parser.add_argument("--objects", default=None,
                        help="object database folder (default: each spec's object_db, under <cache>/objects)")
    parser.add_argument("--limit", type=int, default=None, help="only the first N scenes")
    parser.add_argument("--out", help="output folder (attempts.jsonl, summary.md, summary.json; required)")
    parser.add_argument("--cost", choices=COST_VARIANTS, default=None, help="override antipodal.cost")
    parser.add_argument("--noisy", action="store_true",
                        help=f"SimKinect depth for the methods that observe the scene ({', '.join(NOISY_METHODS)})")
    parser.add_argument("--save-trajectories", action="store_true",
                        help="also write each attempt's joint commands to <out>/trajectories/")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _shortcut_overrides(args: argparse.Namespace) -> dict:
    """``--cost`` and ``--noisy`` as config overrides (``antipodal.cost``, ``explore.noisy_depth``)."""
    over: dict = {}
    if args.cost is not None:
        over["antipodal"] = {"cost": args.cost}
    if args.noisy:
        over["explore"] = {"noisy_depth": True}
    return over


def _run_benchmark(parser: argparse.ArgumentParser, args: argparse.Namespace, overrides: dict) -> int:
    from grasp.benchmark import run_benchmark
    from grasp.config import GraspConfig

    if args.noisy and args.method not in NOISY_METHODS:
        parser.error(f"--noisy applies to the methods that observe the scene only ({', '.join(NOISY_METHODS)})")
    cfg = config_from_args(parser, GraspConfig, args, overrides, default=DEFAULT_CONFIG, what="grasp config",
                           extra=_shortcut_overrides)
    missing = [flag for flag, value in (("--scenes", args.scenes), ("--out", args.out)) if not value]
    if missing:
        parser.error(f"the following arguments are required: {', '.join(missing)}")
    summary = run_benchmark(args.scenes, args.method, cfg, args.out, twins=args.twins,
                            progress=not args.no_progress, limit=args.limit, objects=args.objects,
                            save_trajectories=args.save_trajectories)
    print(summary.to_markdown())
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m grasp", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_assets(sub.add_parser("assets", help="prepare the Panda assets"))
    benchmark = sub.add_parser("benchmark", help="run a grasp benchmark",
                               formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_benchmark(benchmark)
    argv = list(sys.argv[1:] if argv is None else argv)
    overrides: dict = {}
    if argv[:1] == ["benchmark"]:  # `--key value` overrides any GraspConfig field
        from grasp.config import GraspConfig

        try:
            rest, overrides = split_overrides(argv[1:], config_fields(GraspConfig), own_options(benchmark))
        except ValueError as e:
            benchmark.error(str(e))
        argv = ["benchmark", *rest]
    args = parser.parse_args(argv)
    if args.command == "assets":
        return _run_assets(args)
    if args.command == "benchmark":
        return _run_benchmark(benchmark, args, overrides)
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
