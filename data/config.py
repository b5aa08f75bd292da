"""Dataset configuration: ``configs/data/*.yaml`` -> typed dataclasses.

Unknown keys are errors that name the key and the file, so a typo never silently falls
back to a default.
"""

from __future__ import annotations

import dataclasses
import numbers
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from data.render import RenderConfig
from data.scenes import SamplerConfig
from data.sim import PhysicsConfig
from data.viewpoints import ViewpointConfig


@dataclass(frozen=True)
class ObjectsConfig:
    """Which object database: procedural (``counts_scale`` x the thesis counts) or a
    ShapeNet import; ``root`` None = the cache default for the seed."""

    root: str | None = None
    counts_scale: float = 1.0
    shapenet: str | None = None


@dataclass(frozen=True)
class SceneSetConfig:
    """One set of scenes: how many, from which model split, which views to render.

    ``views``: ``"all"`` (every viewpoint), ``"none"`` (specs only, e.g. grasp scenes),
    ``"top-down"`` (view 0), an integer n (n views interleaved, e.g. 121) or a list of
    view indices.
    """

    count: int
    models: str = "train"
    views: Any = "all"

    def view_indices(self, n_views: int) -> list[int]:
        from data.viewpoints import interleave

        v = self.views
        if v == "all":
            return list(range(n_views))
        if v in ("none", None):
            return []
        if v == "top-down":
            return [0]
        if isinstance(v, int):
            return [int(i) for i in interleave(n_views, min(v, n_views))]
        if isinstance(v, list) and all(isinstance(i, int) and 0 <= i < n_views for i in v):
            return sorted(set(v))
        raise ValueError(f"views must be 'all', 'none', 'top-down', an integer or a list of indices < {n_views}, got {v!r}")


@dataclass(frozen=True)
class NoiseConfig:
    """SimKinect noise written beside the clean depth as ``{id}_depth_noisy.png``.

    ``baseline_m`` times the camera's fx gives SimKinect's focal_baseline."""

    enabled: bool = True
    baseline_m: float = 0.075


@dataclass(frozen=True)
class DatasetConfig:
    """A whole dataset: objects -> scenes -> views -> frames."""

    seed: int = 0
    objects: ObjectsConfig = ObjectsConfig()
    sampler: SamplerConfig = SamplerConfig()
    sets: dict[str, SceneSetConfig] = field(default_factory=lambda: {
        "train": SceneSetConfig(80, "train", "all"),
        "test": SceneSetConfig(30, "test", 121),
        "grasp": SceneSetConfig(50, "all", "none"),
    })
    viewpoints: ViewpointConfig = ViewpointConfig()
    render: RenderConfig = RenderConfig()
    noise: NoiseConfig = NoiseConfig()
    physics: PhysicsConfig = PhysicsConfig()
    png_compression: int = 1

    @classmethod
    def from_yaml(cls, path: str | os.PathLike[str]) -> DatasetConfig:
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"dataset config not found: {path}")
        try:
            raw = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as e:
            raise ValueError(f"{path}: invalid YAML ({e})") from None
        return from_dict(cls, raw, str(path))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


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
