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
    from data.config import DatasetConfig
    from data.objects import cli as objects_cli
    from data.typed_config import config_fields, config_from_args, own_options, split_overrides

    objects_cli.add_arguments(sub.add_parser("objects", help="build the object database"))
    generate = sub.add_parser("generate", help="generate a dataset from a config",
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    generate_cli.add_arguments(generate)

    argv = list(sys.argv[1:] if argv is None else argv)
    overrides: dict = {}
    if argv[:1] == ["generate"]:  # only generation has a config; `--key value` overrides any of its fields
        try:
            rest, overrides = split_overrides(argv[1:], config_fields(DatasetConfig), own_options(generate))
        except ValueError as e:
            generate.exit(2, f"{generate.prog}: error: {e}\n")
        argv = ["generate", *rest]
    args = parser.parse_args(argv)
    try:
        if args.command == "objects":
            return objects_cli.run(args)
        cfg = config_from_args(generate, DatasetConfig, args, overrides, what="dataset config")
        return generate_cli.run(args, cfg)
    except (ValueError, FileNotFoundError) as e:  # bad config or input: the message names it
        print(f"python -m data {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
