"""Dataset configuration: ``configs/data/*.yaml`` -> typed dataclasses.

Unknown keys are errors that name the key and the file, so a typo never silently falls
back to a default.
"""

from __future__ import annotations

import dataclasses
import os
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from data.render import RenderConfig
from data.scene_spec import TableSpec
from data.scenes import SamplerConfig
from data.sim import PhysicsConfig, StabilityConfig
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


_NESTED = {
    "objects": ObjectsConfig, "sampler": SamplerConfig, "viewpoints": ViewpointConfig,
    "render": RenderConfig, "noise": NoiseConfig, "physics": PhysicsConfig,
    "stability": StabilityConfig, "table": TableSpec,
}


def from_dict(cls: type, raw: dict[str, Any], where: str) -> Any:
    """Build dataclass ``cls`` from ``raw``, recursing into nested config dataclasses."""
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: expected a mapping for {cls.__name__}, got {type(raw).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(raw) - set(fields)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)} for {cls.__name__}; known: {sorted(fields)}")
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        sub = f"{where}:{key}"
        if key == "sets" and cls is DatasetConfig:
            kwargs[key] = {name: from_dict(SceneSetConfig, v, f"{sub}.{name}") for name, v in value.items()}
        elif key in _NESTED and isinstance(value, dict):
            kwargs[key] = from_dict(_NESTED[key], value, sub)
        else:
            hint = typing.get_type_hints(cls).get(key)
            if typing.get_origin(hint) is tuple and isinstance(value, list):
                value = tuple(value)
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: {e}") from None
