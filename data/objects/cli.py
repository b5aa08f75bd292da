"""``python -m data objects``: build, import or summarise an object database."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from data.objects.database import THESIS_COUNTS, ObjectDatabase, scale_counts
from data.paths import object_db_root


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``objects`` subcommand."""
    parser.add_argument("--out", type=Path, default=None,
                        help="database folder (default: cache/objects/procedural-seed<SEED>, "
                             "or cache/objects/shapenet-seed<SEED> with --shapenet)")
    parser.add_argument("--seed", type=int, default=0, help="generator / split seed (default 0)")
    parser.add_argument("--counts-scale", type=float, default=1.0,
                        help="multiply the thesis counts (bottle 28/22, bowl 121/41, can 76/32, mug 126/84), "
                             "e.g. 0.1 for a small demo database")
    parser.add_argument("--shapenet", type=Path, default=None,
                        help="import a ShapeNetCore v2 folder (<root>/<synset>/<id>/models/model_normalized.obj) "
                             "instead of generating procedural models (models that fail are listed under "
                             "'skipped' in index.json)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="build processes")
    parser.add_argument("--summary", action="store_true",
                        help='print {category: {"train": n, "test": n}} as JSON (builds first if needed)')
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Build (or open) the database and optionally print its summary; returns the exit code."""
    progress = not args.no_progress
    if args.shapenet is not None:
        from data.objects.shapenet import import_shapenet

        out = args.out or object_db_root(seed=args.seed, shapenet=True)
        db = import_shapenet(args.shapenet, out, seed=args.seed, progress=progress, workers=args.workers,
                             skip_failures=True)
    else:
        out = args.out or object_db_root(seed=args.seed, counts_scale=args.counts_scale)
        counts = THESIS_COUNTS if args.counts_scale == 1.0 else scale_counts(THESIS_COUNTS, args.counts_scale)
        db = ObjectDatabase.ensure(out, seed=args.seed, counts=counts, progress=progress, workers=args.workers)
    if args.summary:
        print(json.dumps(db.summary()))
    else:
        print(f"{db.id}: {len(db)} models in {db.root}")
    return 0
