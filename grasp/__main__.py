"""``python -m grasp``: the grasping stage's command line.

Subcommands:
  assets    prepare the cleaned Panda URDF, convex collision meshes and SRDF under the
            cache folder (idempotent; ``scripts/setup.sh`` runs it)
"""

from __future__ import annotations

import argparse
import sys


def _add_assets(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")
    parser.add_argument("--cache-root", default=None,
                        help="folder for the robot assets (default: <cache>/robot)")
    parser.add_argument("--regenerate-srdf", action="store_true",
                        help="re-run MPlib's collision sampler (minutes) and rewrite the shipped "
                             "grasp/assets/panda.srdf; for maintainers after a pybullet update")


def _run_assets(args: argparse.Namespace) -> int:
    from grasp.robot import PandaAssets, regenerate_shipped_srdf

    if args.regenerate_srdf:
        path = regenerate_shipped_srdf(verbose=not args.quiet)
        if not args.quiet:
            print(f"wrote {path}")
    assets = PandaAssets.ensure(cache_root=args.cache_root, verbose=not args.quiet)
    if not args.quiet:
        print(f"urdf: {assets.urdf}\nsrdf: {assets.srdf}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m grasp", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_assets(sub.add_parser("assets", help="prepare the Panda assets"))
    args = parser.parse_args(argv)
    if args.command == "assets":
        return _run_assets(args)
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
