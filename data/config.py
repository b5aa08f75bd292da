"""Dataset configuration: ``configs/data/*.yaml`` -> typed dataclasses.

Unknown keys are errors that name the key and the file, so a typo never silently falls
back to a default.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any

from data.render import RenderConfig
from data.scenes import SamplerConfig
from data.sim import PhysicsConfig
from data.typed_config import from_dict, read_yaml
from data.viewpoints import ViewpointConfig

__all__ = ["DatasetConfig", "NoiseConfig", "ObjectsConfig", "SceneSetConfig", "from_dict"]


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
        return from_dict(cls, read_yaml(path, "dataset config"), str(path))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
