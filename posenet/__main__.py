"""``python -m posenet <command>``: the pose network's command line.

Training and evaluation through LightningCLI (``python -m posenet fit --help``)::

    fit | validate | test | predict   --config configs/posenet/<name>.yaml [--key value ...]

and plain commands::

    evaluate   NOCS-protocol mAP tables from result JSON (e.g. what predict wrote)
    export     Lightning checkpoint -> inference bundle for posenet.Predictor
    infer      a bundle or shipped model over dataset frames -> result JSON

Each plain subcommand lives in its own module with ``add_arguments(parser)`` and
``run(args) -> int``; :data:`SUBCOMMANDS` maps the command name to that module. The
LightningCLI commands (:data:`LIGHTNING_SUBCOMMANDS`) go to :func:`posenet.cli.main`, which
parses their arguments itself.
"""

from __future__ import annotations

import os

# Must precede the first torch import: on a machine whose cores are shared, OpenMP threads
# that spin while waiting make small CPU ops several times slower (measured 5-10x).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import importlib  # noqa: E402
import sys  # noqa: E402

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "evaluate": ("posenet.evaluate", "NOCS-protocol pose mAP tables and plots from result files"),
    "export": ("posenet.export", "Lightning checkpoint -> self-contained inference bundle (model.pt)"),
    "infer": ("posenet.infer", "a bundle or shipped model over dataset frames -> per-frame result JSON"),
}
"""command -> (module, one-line help)."""

LIGHTNING_SUBCOMMANDS: dict[str, str] = {
    "fit": "train (LightningCLI; --config configs/posenet/<name>.yaml)",
    "validate": "evaluate a checkpoint on the validation set (LightningCLI)",
    "test": "evaluate a checkpoint on the test set (LightningCLI)",
    "predict": "write per-frame result JSON for the test set (LightningCLI)",
}
"""The LightningCLI subcommands, handled by :func:`posenet.cli.main`."""


def main(argv: list[str] | None = None) -> int:
    words = list(sys.argv[1:] if argv is None else argv)
    if words and words[0] in LIGHTNING_SUBCOMMANDS:
        from posenet.cli import main as lightning_main

        # None: LightningCLI reads sys.argv itself (it warns when given both).
        return lightning_main(None if argv is None else words)
    parser = argparse.ArgumentParser(prog="python -m posenet", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, help_text in LIGHTNING_SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    for name, (module, help_text) in SUBCOMMANDS.items():
        mod = importlib.import_module(module)
        mod.add_arguments(sub.add_parser(name, help=help_text, description=mod.__doc__,
                                         formatter_class=argparse.RawDescriptionHelpFormatter))
    args = parser.parse_args(words)
    return importlib.import_module(SUBCOMMANDS[args.command][0]).run(args)


if __name__ == "__main__":
    sys.exit(main())
