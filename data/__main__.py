"""``python -m data``: build the object database, generate datasets.

Subcommands:
  objects   build (or summarise) the object database
  generate  objects -> scenes -> views -> frames, resumable, shardable
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m data", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    from data import generate as generate_cli
    from data.objects import cli as objects_cli

    objects_cli.add_arguments(sub.add_parser("objects", help="build the object database"))
    generate_cli.add_arguments(sub.add_parser("generate", help="generate a dataset from a config"))

    args = parser.parse_args(argv)
    try:
        if args.command == "objects":
            return objects_cli.run(args)
        return generate_cli.run(args)
    except (ValueError, FileNotFoundError) as e:  # bad config or input: the message names it
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
