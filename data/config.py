"""Dataset configuration: ``configs/data/*.yaml`` -> typed dataclasses.

Unknown keys are errors that name the key and the file, so a typo never silently falls
back to a default.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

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
    dataclasses recurse per entry, lists become tuples where a tuple is declared. An
    instance of ``cls`` is returned as is. Errors name ``where``, the key path and the key.
    The one config reader of the project (``recon`` and ``grasp`` configs use it too)."""
    if isinstance(raw, cls):
        return raw
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: expected a mapping for {cls.__name__}, got {type(raw).__name__}")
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


def _from_hint(hint: Any, value: Any, where: str) -> Any:
    """``value`` of a field typed ``hint`` (see :func:`from_dict`)."""
    options = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, types.UnionType) else (hint,)
    if isinstance(value, dict):
        for option in options:
            if dataclasses.is_dataclass(option) and isinstance(option, type):
                return from_dict(option, value, where)
            args = typing.get_args(option)
            if typing.get_origin(option) is dict and len(args) == 2 and dataclasses.is_dataclass(args[1]):
                return {k: from_dict(args[1], v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list | tuple) and any(typing.get_origin(o) is tuple for o in options):
        return _tuples(value)
    return value


def _tuples(value: Any) -> Any:
    """Lists (nested too) as tuples."""
    return tuple(_tuples(v) for v in value) if isinstance(value, list | tuple) else value
