"""The one config reader of the project: YAML files and command-line overrides -> typed,
frozen dataclasses (the dataset, recon, grasp and demo configs).

* :func:`read_yaml`: a YAML file as a mapping; a missing file, invalid YAML or a document
  that is not a mapping is an error naming the file.
* :func:`from_dict`: a mapping -> a config dataclass, every value checked against its
  field's type; unknown keys and wrong types are errors naming where the value came from
  (file and key), the expected type and the value.
* The command line of every stage (:func:`add_config_arguments`, :func:`parse_config`), in
  the style of the pose network's LightningCLI: ``--config FILE`` (may repeat: later files
  win key by key), a dotted override of any field (``--render.width 320`` or
  ``--refinement.clearance_m=0.004``; the value is read as YAML, so ``false``, ``3``,
  ``[0, 5]`` and ``null`` mean what they say), and ``--print_config`` (the resulting config
  as YAML, then exit; its output is itself a valid ``--config`` file).

Imports neither SAPIEN nor torch, so a command line can list its options cheaply.
"""

from __future__ import annotations

import argparse
import dataclasses
import numbers
import os
import re
import sys
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

T = typing.TypeVar("T")

COMMAND_LINE = "command line"


def read_yaml(path: str | os.PathLike[str], what: str = "config") -> dict[str, Any]:
    """The YAML mapping in ``path`` (``{}`` for an empty file); ``FileNotFoundError`` /
    ``ValueError`` naming ``what`` and the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: invalid YAML ({e})") from None
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: a {what} must be a mapping of keys to values, got {type(raw).__name__}")
    return raw


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``base`` updated by ``over``, key by key into nested mappings (neither is changed)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def to_plain(cfg: Any) -> Any:
    """A config dataclass as plain YAML-able data: mappings, lists, scalars."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return {f.name: to_plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, dict):
        return {k: to_plain(v) for k, v in cfg.items()}
    if isinstance(cfg, list | tuple):
        return [to_plain(v) for v in cfg]
    if isinstance(cfg, Path):
        return str(cfg)
    if isinstance(cfg, np.generic):
        return cfg.item()
    return cfg


def dump_yaml(cfg: Any) -> str:
    """``cfg`` (a config dataclass or mapping) as a YAML document."""
    return yaml.safe_dump(to_plain(cfg), sort_keys=False)


# ============================================================================ the command line

_OVERRIDE = re.compile(r"^--([A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*)(?:=(.*))?$", re.DOTALL)


def add_config_arguments(parser: argparse.ArgumentParser, default: str | os.PathLike[str] | None = None,
                         what: str = "config") -> None:
    """``--config`` (repeatable) and ``--print_config`` on ``parser``; dotted overrides are
    taken by :func:`parse_config`."""
    parser.add_argument("--config", action="append", default=None, metavar="FILE",
                        help=f"{what} YAML (repeatable: later files win key by key)"
                             + (f"; default {default}" if default is not None else ""))
    parser.add_argument("--print_config", action="store_true",
                        help="print the resulting config as YAML and exit (dotted overrides included)")
    parser.epilog = ((parser.epilog + "\n\n") if parser.epilog else "") + (
        "Any config field can be set on the command line by its key, dotted below the top level: "
        "--key value, --section.key value or --section.key=value (the value is read as YAML: true, 3, "
        "[0, 5], null).")


def split_overrides(argv: list[str], fields: typing.Iterable[str] = (),
                    reserved: typing.Iterable[str] = ()) -> tuple[list[str], dict[str, Any]]:
    """(the arguments that are not overrides, the overrides as a nested mapping).
    ``--a.b value`` and ``--a.b=value`` set ``a: {b: value}``, the value read as YAML; an
    undotted ``--a value`` is an override when ``a`` is one of the config's top-level
    ``fields`` and not one of the command's own ``reserved`` option strings."""
    top, own = set(fields), set(reserved)
    rest: list[str] = []
    over: dict[str, Any] = {}
    i = 0
    while i < len(argv):
        m = _OVERRIDE.match(argv[i])
        name = m.group(1) if m else None
        if name is None or ("." not in name and (name not in top or f"--{name}" in own)):
            rest.append(argv[i])
            i += 1
            continue
        text = m.group(2)
        if text is None:
            if i + 1 >= len(argv):
                raise ValueError(f"{COMMAND_LINE}: --{name} needs a value")
            text, i = argv[i + 1], i + 2
        else:
            i += 1
        try:
            value = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError:
            value = text  # not YAML: the literal string (the reader then checks its type)
        node = over
        *parents, leaf = name.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"{COMMAND_LINE}: --{name} conflicts with another override of {p}")
        node[leaf] = value
    return rest, over


def config_fields(cls: type) -> list[str]:
    """The top-level field names of config dataclass ``cls`` (what an undotted override may set)."""
    return [f.name for f in dataclasses.fields(cls)]


def own_options(parser: argparse.ArgumentParser) -> set[str]:
    """Every option string of ``parser`` and of its subcommands' parsers."""
    out = set(parser._option_string_actions)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out |= own_options(sub)
    return out


def resolve_config(cls: type[T], files: list[str | os.PathLike[str]], overrides: dict[str, Any] | None = None,
                   what: str = "config") -> T:
    """``cls`` from the YAML ``files`` in order, then ``overrides`` (a nested mapping: the
    dotted overrides and a stage's own shortcut flags); errors name every source."""
    raw: dict[str, Any] = {}
    for f in files:
        raw = merge(raw, read_yaml(f, what))
    where = " + ".join([str(f) for f in files] + ([COMMAND_LINE] if overrides else [])) or "defaults"
    return from_dict(cls, merge(raw, overrides or {}), where)


def parse_config(parser: argparse.ArgumentParser, cls: type[T], argv: list[str] | None = None, *,
                 default: str | os.PathLike[str] | None = None, what: str = "config",
                 extra: Callable[[argparse.Namespace], dict[str, Any]] | None = None
                 ) -> tuple[argparse.Namespace, T]:
    """Parse ``argv`` with ``parser`` (which has :func:`add_config_arguments`) into
    (namespace, config): the ``--config`` files in order (``default`` when none is given and
    it exists), then ``extra(args)`` (the stage's own shortcut flags as a nested mapping),
    then the dotted overrides. ``--print_config`` prints the result and exits 0; a bad key
    or value exits 2 with a message naming its source (a file or the command line) and the
    key. ``args.config`` becomes the list of files read."""
    try:
        rest, over = split_overrides(list(sys.argv[1:] if argv is None else argv), config_fields(cls),
                                     own_options(parser))
    except ValueError as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    args = parser.parse_args(rest)
    return args, config_from_args(parser, cls, args, over, default=default, what=what, extra=extra)


def config_from_args(parser: argparse.ArgumentParser, cls: type[T], args: argparse.Namespace,
                     overrides: dict[str, Any], *, default: str | os.PathLike[str] | None = None,
                     what: str = "config", extra: Callable[[argparse.Namespace], dict[str, Any]] | None = None) -> T:
    """The second half of :func:`parse_config`, for a command line with subcommands that
    splits the overrides off (:func:`split_overrides`) before its own parsing."""
    files = list(args.config or ([] if default is None or not Path(default).is_file() else [default]))
    try:
        cfg = resolve_config(cls, files, merge(extra(args) if extra else {}, overrides), what)
    except (ValueError, FileNotFoundError) as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    args.config = files
    if args.print_config:
        sys.stdout.write(dump_yaml(cfg))
        parser.exit(0)
    return cfg


# ============================================================================ mapping -> dataclass


def from_dict(cls: type, raw: Any, where: str) -> Any:
    """Build dataclass ``cls`` from the mapping ``raw`` (a YAML section), led by the type hints:
    fields typed as a config dataclass (or ``X | None``) recurse, ``dict[str, X]`` of
    dataclasses recurse per entry, lists become tuples where a tuple is declared. Every value
    is checked against its field's annotation (:func:`_from_hint`): ``bool`` must be a real
    boolean, ``int`` an integer (not a float, string or bool), ``float`` a number, ``str`` a
    string, ``Literal`` one of its values, ``Any`` anything. An instance of ``cls`` is
    returned as is. Errors name ``where`` (file and section), the key, the expected type and
    the value given. The one config reader of the project (``recon`` and ``grasp`` configs
    use it too)."""
    if isinstance(raw, cls):
        return raw
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: expected a mapping for {cls.__name__}, got {raw!r} ({type(raw).__name__})")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(raw) - names
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)} for {cls.__name__}; known: {sorted(names)}")
    kwargs = {key: _from_hint(hints[key], value, f"{where}:{key}") for key, value in raw.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: {e}") from None


class _Mismatch(Exception):
    """A value that does not fit a type hint (turned into one ``ValueError`` by :func:`_from_hint`)."""


def _from_hint(hint: Any, value: Any, where: str) -> Any:
    """``value`` of a field typed ``hint`` (see :func:`from_dict`), checked and converted
    (lists to tuples, mappings to dataclasses); ``ValueError`` naming ``where``, the
    expected type and the value when it does not fit."""
    try:
        return _convert(hint, value, where)
    except _Mismatch:
        raise ValueError(f"{where}: expected {_type_name(hint)}, got {value!r} ({type(value).__name__})") from None


def _convert(hint: Any, value: Any, where: str) -> Any:
    """``value`` as ``hint`` describes it; ``_Mismatch`` when it does not fit. Errors inside
    a nested dataclass are raised as they are (they name their own key)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        for option in options:  # a mapping goes to the first dataclass (or dict) option
            if isinstance(value, dict) and (dataclasses.is_dataclass(option) or typing.get_origin(option) is dict):
                return _convert(option, value, where)
        for option in options:
            try:
                return _convert(option, value, where)
            except _Mismatch:
                pass
        raise _Mismatch
    if origin is typing.Literal:
        if any(value == a and type(value) is type(a) for a in args):
            return value
        raise _Mismatch
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if isinstance(value, hint | dict):
            return from_dict(hint, value, where)
        raise _Mismatch
    if origin is dict:
        if not isinstance(value, dict):
            raise _Mismatch
        key_hint, value_hint = args or (Any, Any)
        return {_from_hint(key_hint, k, f"{where}.{k}"): _from_hint(value_hint, v, f"{where}.{k}")
                for k, v in value.items()}
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise _Mismatch
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise _Mismatch
            items = args
        else:
            items = (args[0] if args else Any,) * len(value)
        out = [_convert(h, v, where) for h, v in zip(items, value, strict=True)]
        return tuple(out) if origin is tuple else out
    if hint is bool:
        if isinstance(value, bool | np.bool_):
            return value
        raise _Mismatch
    if hint is int:
        if isinstance(value, numbers.Integral) and not isinstance(value, bool):
            return value
        raise _Mismatch
    if hint is float:
        if isinstance(value, numbers.Real) and not isinstance(value, bool):
            return value
        raise _Mismatch
    if isinstance(hint, type) and not isinstance(value, hint):
        raise _Mismatch
    return value


def _type_name(hint: Any) -> str:
    """``hint`` as a reader says it: ``an integer``, ``a number or None``, ``one of ['a', 'b']``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join("None" if a is type(None) else _type_name(a) for a in args)
    if origin is typing.Literal:
        return f"one of {list(args)}"
    if origin is tuple and args and args[-1] is not Ellipsis:
        kinds = sorted({_type_name(a) for a in args})
        return f"a list of {len(args)} items, each {' or '.join(kinds)}"
    if origin in (tuple, list):
        return f"a list, each item {_type_name(args[0])}" if args else "a list"
    if origin is dict:
        return "a mapping"
    if dataclasses.is_dataclass(hint):
        return f"a mapping for {hint.__name__}"
    names = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
    return names.get(hint, getattr(hint, "__name__", str(hint)))
