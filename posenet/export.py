"""``python -m posenet export``: a Lightning checkpoint -> a self-contained inference bundle.

The bundle is a plain dict saved with ``torch.save`` and readable with
``torch.load(path, weights_only=True)`` (tensors, str, int, float, bool, None, lists and
dicts only: loading it runs no code)::

    {
      "format": "tabletop-twin/ffb6d-8obb-bundle",   # BUNDLE_FORMAT
      "format_version": "1.5",                       # BUNDLE_FORMAT_VERSION (major.minor)
      "package_version": "0.1.0",                    # tabletop-twin that wrote it
      "network": {...},        # FFB6DConfig.to_dict()
      "inputs": {"image_size": [w, h], "n_points": n, "min_depth": m, "max_depth": m},
      "voting": {...},         # VotingConfig fields ("tabletop": the tabletop prior's, or None; since 1.1)
      "class_names": ["BG", "bottle", ...],   # index = class id
      "state_dict": {...},     # FFB6D weights (no "net." prefix), float32
      "metadata": {"source": ..., "epoch": e, "global_step": s},
    }

A bundle is refused (``IncompatibleBundleError``) when its ``format`` differs or its format
major version differs from this package's; the message names both versions.

Examples::

    python -m posenet export --ckpt outputs/posenet/tiny/checkpoints/last.ckpt --out model.pt
    python -m posenet export --bundle old.pt --tabletop on --out model.pt   # same weights, prior on
    python -m posenet export --bundle old.pt --voting bandwidth=0.03 --out model.pt
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Mapping
from dataclasses import asdict, fields, replace
from pathlib import Path
from typing import Any

import torch

from data.atomic import write_atomic
from data.sampling import InputConfig
from posenet.network import FFB6DConfig
from posenet.version import BUNDLE_FORMAT, BUNDLE_FORMAT_VERSION, __version__, major
from posenet.voting import TABLETOP_CHOICES, VotingConfig, with_tabletop

REQUIRED_KEYS = ("format", "format_version", "package_version", "network", "inputs", "voting", "class_names",
                 "state_dict")


class IncompatibleBundleError(ValueError):
    """A bundle of another format or of an incompatible format version."""


def _plain(x: Any) -> Any:
    """``x`` with every tuple made a list, recursively (a bundle holds lists and dicts only)."""
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def voting_dict(voting: VotingConfig) -> dict[str, Any]:
    """The voting settings as a bundle stores them: plain dicts, lists and numbers."""
    return _plain(asdict(voting))


def make_bundle(
    network: FFB6DConfig,
    state_dict: Mapping[str, torch.Tensor],
    inputs: InputConfig,
    voting: VotingConfig,
    class_names: list[str],
    metadata: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The bundle dict (see the module docstring); tensors are detached, contiguous, on the CPU."""
    if len(class_names) != network.num_classes:
        raise ValueError(f"make_bundle: {len(class_names)} class names for {network.num_classes} classes")
    return {
        "format": BUNDLE_FORMAT,
        "format_version": BUNDLE_FORMAT_VERSION,
        "package_version": __version__,
        "network": network.to_dict(),
        "inputs": inputs.to_dict(),
        "voting": voting_dict(voting),
        "class_names": [str(c) for c in class_names],
        "state_dict": {k: v.detach().cpu().contiguous().clone() for k, v in state_dict.items()},
        "metadata": dict(metadata or {}),
    }


def bundle_from_checkpoint(ckpt: str | os.PathLike[str] | Mapping[str, Any], source: str | None = None) -> dict[str, Any]:
    """A bundle from a :class:`~posenet.module.PoseModule` Lightning checkpoint (path or loaded dict).

    The checkpoint is read with ``weights_only=True``. Inputs and class names come from the
    checkpoint's ``posenet`` entry (written by ``PoseModule.on_save_checkpoint``); older
    checkpoints without it fall back to the network config's image size and point count.
    """
    from posenet.module import class_names as default_class_names

    if not isinstance(ckpt, Mapping):
        source = source or str(ckpt)
        ckpt = read_torch_file(ckpt)
    source = source or "<checkpoint>"
    for key in ("state_dict", "hyper_parameters"):
        if key not in ckpt:
            raise ValueError(f"{source}: not a PoseModule checkpoint (no {key!r}; keys {sorted(map(str, ckpt))})")
    hp = ckpt["hyper_parameters"]
    if "network" not in hp:
        raise ValueError(f"{source}: hyper_parameters have no 'network' (not a PoseModule checkpoint)")
    network = _network_config(hp["network"], source)
    voting = _voting_config(hp.get("voting", {}), source)
    extra = ckpt.get("posenet") or {}
    if "inputs" in extra:
        inputs = InputConfig.from_dict(extra["inputs"])
    else:
        inputs = InputConfig(image_size=(network.image_width, network.image_height), n_points=network.n_points)
    names = list(extra.get("class_names") or default_class_names(network.num_classes))
    state = {k[len("net."):]: v for k, v in ckpt["state_dict"].items() if k.startswith("net.")}
    if not state:
        raise ValueError(f"{source}: the checkpoint's state_dict has no 'net.*' weights")
    meta = {"source": str(source), "epoch": int(ckpt.get("epoch", -1)), "global_step": int(ckpt.get("global_step", -1))}
    return make_bundle(network, state, inputs, voting, names, meta)


def save_bundle(bundle: Mapping[str, Any], path: str | os.PathLike[str]) -> Path:
    """Validate and write ``bundle`` atomically with ``torch.save``."""
    check_bundle(bundle, str(path))
    return write_atomic(path, lambda tmp: torch.save(dict(bundle), tmp))


def load_bundle(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a bundle with ``torch.load(weights_only=True)`` and check it (see :func:`check_bundle`)."""
    obj = read_torch_file(path)
    if not isinstance(obj, Mapping) or "format" not in obj:
        raise ValueError(f"{path}: not a posenet bundle (no 'format' key)")
    return check_bundle(obj, str(path))


def check_bundle(bundle: Mapping[str, Any], source: str = "<bundle>") -> dict[str, Any]:
    """Raise if ``bundle`` is of another format / major version or misses keys; returns it as a dict."""
    if not isinstance(bundle, Mapping):
        raise ValueError(f"{source}: a bundle must be a dict, got {type(bundle).__name__}")
    fmt = bundle.get("format")
    version = str(bundle.get("format_version", "?"))
    writer = bundle.get("package_version", "?")
    ours = f"format {BUNDLE_FORMAT!r} version {BUNDLE_FORMAT_VERSION} (tabletop-twin {__version__})"
    if fmt != BUNDLE_FORMAT:
        raise IncompatibleBundleError(
            f"{source}: bundle format {fmt!r} version {version} (written by tabletop-twin {writer}) is not "
            f"this package's {ours}"
        )
    try:
        same_major = major(version) == major(BUNDLE_FORMAT_VERSION)
    except ValueError:
        same_major = False
    if not same_major:
        raise IncompatibleBundleError(
            f"{source}: bundle format version {version} (written by tabletop-twin {writer}) is incompatible with "
            f"{ours}; re-export the checkpoint with this version (python -m posenet export)"
        )
    missing = [k for k in REQUIRED_KEYS if k not in bundle]
    if missing:
        raise ValueError(f"{source}: bundle lacks {missing}")
    return dict(bundle)


def bundle_configs(bundle: Mapping[str, Any], source: str = "<bundle>") -> tuple[FFB6DConfig, InputConfig, VotingConfig]:
    """The typed network, input and voting configs of a checked bundle."""
    try:
        inputs = InputConfig.from_dict(bundle["inputs"])
    except (TypeError, ValueError) as err:
        raise ValueError(f"{source}: bad 'inputs': {err}") from None
    return _network_config(bundle["network"], source), inputs, _voting_config(bundle["voting"], source)


def _network_config(d: Any, source: str) -> FFB6DConfig:
    if isinstance(d, FFB6DConfig):
        return d
    try:
        return FFB6DConfig.from_dict(d)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{source}: bad network config: {err}") from None


def _voting_config(d: Any, source: str) -> VotingConfig:
    if isinstance(d, VotingConfig):
        return d
    known = {f.name for f in fields(VotingConfig)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"{source}: voting config has unknown fields {unknown}")
    try:
        return VotingConfig(**dict(d))
    except (TypeError, ValueError) as err:
        raise ValueError(f"{source}: bad voting config: {err}") from None


def read_torch_file(path: str | os.PathLike[str]) -> Any:
    """``torch.load(path, weights_only=True)`` on the CPU; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such checkpoint or bundle: {path}")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: the file is empty (0 bytes), not a checkpoint or bundle")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises UnpicklingError / RuntimeError / EOFError, with long texts or none
        first_line = next(iter(str(err).splitlines()), "") or type(err).__name__
        raise ValueError(
            f"{path}: cannot be read with torch.load(weights_only=True) (not a checkpoint/bundle, or it holds "
            f"objects other than tensors and plain types): {first_line}"
        ) from None


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--ckpt", type=Path, help="PoseModule Lightning checkpoint (.ckpt)")
    source.add_argument("--bundle", type=Path, help="an exported bundle, written again (with --tabletop)")
    parser.add_argument("--out", required=True, type=Path, help="bundle file to write (e.g. model.pt)")
    parser.add_argument("--tabletop", choices=TABLETOP_CHOICES, default="bundle",
                        help="the tabletop prior in the voting settings (posenet.tabletop): as the source has it "
                             "(default), on (this version's default settings) or off")
    parser.add_argument("--voting", action="append", default=[], metavar="FIELD=VALUE",
                        help="set one voting setting (posenet.voting.VotingConfig, e.g. bandwidth=0.03; "
                             "repeatable; 'none' for None); the weights stay as they are")


def with_voting_tabletop(bundle: Mapping[str, Any], choice: str, source: str) -> dict[str, Any]:
    """``bundle`` with its voting's tabletop prior as ``choice`` says (:func:`posenet.voting.with_tabletop`),
    in this package's bundle format version."""
    return with_voting(bundle, with_tabletop(_voting_config(bundle["voting"], source), choice))


def with_voting(bundle: Mapping[str, Any], voting: VotingConfig) -> dict[str, Any]:
    """``bundle`` with ``voting`` as its voting settings, in this package's bundle format version."""
    return {**bundle, "voting": voting_dict(voting), "format_version": BUNDLE_FORMAT_VERSION}


def parse_voting_settings(items: list[str]) -> dict[str, Any]:
    """``{field: value}`` of ``FIELD=VALUE`` strings naming :class:`VotingConfig` fields
    (not ``tabletop``, which ``--tabletop`` sets): ``none`` is None, ``true``/``false`` a
    bool, a number with ``.`` or ``e`` a float, else an int; raises ValueError naming the
    item at fault."""
    known = {f.name for f in fields(VotingConfig)} - {"tabletop"}
    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name, text = name.strip(), text.strip()
        if not sep or name not in known:
            raise ValueError(f"--voting {item!r}: expected FIELD=VALUE with FIELD one of {sorted(known)}")
        low = text.lower()
        try:
            if low == "none":
                value: Any = None
            elif low in ("true", "false"):
                value = low == "true"
            elif any(ch in low for ch in ".e"):
                value = float(text)
            else:
                value = int(text)
        except ValueError:
            raise ValueError(f"--voting {item!r}: {text!r} is not a number, true/false or none") from None
        out[name] = value
    return out


def with_voting_settings(bundle: Mapping[str, Any], settings: Mapping[str, Any], source: str) -> dict[str, Any]:
    """``bundle`` with the voting ``settings`` (VotingConfig fields) replaced, validated, in
    this package's bundle format version."""
    try:
        voting = replace(_voting_config(bundle["voting"], source), **dict(settings))
    except (TypeError, ValueError) as err:
        raise ValueError(f"{source}: bad voting settings {dict(settings)}: {err}") from None
    return with_voting(bundle, voting)


def run(args: argparse.Namespace) -> int:
    try:
        settings = parse_voting_settings(args.voting)
        if args.ckpt is not None:
            bundle = bundle_from_checkpoint(args.ckpt)
        else:
            bundle = load_bundle(args.bundle)
        if args.tabletop != "bundle" or args.ckpt is None:
            bundle = with_voting_tabletop(bundle, args.tabletop, str(args.ckpt or args.bundle))
        if settings:
            bundle = with_voting_settings(bundle, settings, str(args.ckpt or args.bundle))
        save_bundle(bundle, args.out)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    net = bundle["network"]
    n_params = sum(v.numel() for v in bundle["state_dict"].values())
    print(
        f"wrote {args.out}: {BUNDLE_FORMAT} {BUNDLE_FORMAT_VERSION}, tabletop-twin {__version__}, "
        f"{n_params / 1e6:.2f} M weights, {net['num_classes']} classes, inputs {bundle['inputs']['image_size']} "
        f"x {bundle['inputs']['n_points']} points (epoch {bundle.get('metadata', {}).get('epoch', '?')}, "
        f"step {bundle.get('metadata', {}).get('global_step', '?')})"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m posenet export", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
