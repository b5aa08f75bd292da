"""``SceneSpec``: the JSON-serialisable description of a tabletop scene.

It is the seam between the stages: the scene sampler writes it, the reconstruction writes
the same type, and :mod:`data.sim` turns either into a SAPIEN scene. Poses are world
frame (z up, metres); an object's pose places its canonical frame (NOCS: y up, box
centre origin, metres) after the uniform ``scale`` factor is applied to the model.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from data.atomic import write_json_atomic
from data.conventions import (
    TABLETOP_CATEGORIES,
    matrix_from_quat_wxyz,
    quat_wxyz_from_matrix,
    tilt_deg,
)
from data.jsonio import read_json

SCENE_SPEC_VERSION = 1


@dataclass
class TableSpec:
    """A box table whose top face is the plane ``z = top_z``, centred at x = y = 0.

    ``size`` is (x, y) in metres; ``color`` is linear RGBA; ``texture_seed`` picks the
    procedural wood/cloth texture of the renderer (None: plain colour).
    """

    size: tuple[float, float] = (1.2, 1.0)
    thickness: float = 0.05
    top_z: float = 0.0
    color: tuple[float, float, float, float] = (0.55, 0.42, 0.3, 1.0)
    texture_seed: int | None = None

    def __post_init__(self) -> None:
        self.size = (float(self.size[0]), float(self.size[1]))
        self.color = tuple(float(c) for c in self.color)  # type: ignore[assignment]
        if min(self.size) <= 0 or self.thickness <= 0:
            raise ValueError(f"TableSpec: size and thickness must be positive, got {self.size}, {self.thickness}")


@dataclass
class PlacedObject:
    """One object of a scene.

    ``position`` (metres) and ``quaternion`` (w, x, y, z) place the object's canonical frame
    in the world; ``scale`` multiplies the model's metric mesh uniformly about its box
    centre; ``extents_scale`` (3,) optionally rescales the canonical axes further (the
    reconstruction's 3-DoF rescaling; (1, 1, 1) for generated scenes).
    """

    category: str
    model_id: str
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    scale: float = 1.0
    extents_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    instance_id: int = 0

    def __post_init__(self) -> None:
        if self.category not in TABLETOP_CATEGORIES and self.category not in ("camera", "laptop"):
            raise ValueError(f"PlacedObject: unknown category {self.category!r}")
        self.position = tuple(float(v) for v in self.position)  # type: ignore[assignment]
        self.quaternion = tuple(float(v) for v in self.quaternion)  # type: ignore[assignment]
        self.extents_scale = tuple(float(v) for v in self.extents_scale)  # type: ignore[assignment]
        self.scale = float(self.scale)
        values = (*self.position, *self.quaternion, *self.extents_scale, self.scale)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"PlacedObject {self.category}/{self.model_id}: non-finite pose or scale {values}")
        if self.scale <= 0 or min(self.extents_scale) <= 0:
            raise ValueError(f"PlacedObject {self.category}/{self.model_id}: scale must be positive")
        qn = math.sqrt(sum(q * q for q in self.quaternion))
        if qn < 1e-9:
            raise ValueError(f"PlacedObject {self.category}/{self.model_id}: zero quaternion")
        self.quaternion = tuple(q / qn for q in self.quaternion)  # type: ignore[assignment]

    @property
    def pose(self) -> np.ndarray:
        """4x4 ``T_world_from_canonical`` (rigid, metres)."""
        T = np.eye(4)
        T[:3, :3] = matrix_from_quat_wxyz(self.quaternion)
        T[:3, 3] = self.position
        return T

    @property
    def mesh_scale(self) -> np.ndarray:
        """(3,) per-axis factor applied to the model's canonical mesh."""
        return self.scale * np.asarray(self.extents_scale)

    @property
    def tilt_deg(self) -> float:
        """Angle between canonical up and world +z, degrees."""
        return tilt_deg(self.pose[:3, :3])

    @classmethod
    def from_pose(cls, category: str, model_id: str, pose: np.ndarray, **kw: Any) -> PlacedObject:
        """Build from a 4x4 rigid ``T_world_from_canonical``."""
        pose = np.asarray(pose, dtype=np.float64)
        return cls(
            category=category,
            model_id=model_id,
            position=tuple(pose[:3, 3]),
            quaternion=tuple(quat_wxyz_from_matrix(pose[:3, :3])),
            **kw,
        )


@dataclass
class SceneSpec:
    """A tabletop scene: the table, the objects, and where it came from.

    ``object_db`` names the object database the model ids refer to (a path, or the id of
    the procedural database); ``provenance`` records the generator or reconstruction
    that wrote it (config, seed, source frames, what the refinement changed).
    """

    scene_id: str
    table: TableSpec = field(default_factory=TableSpec)
    objects: list[PlacedObject] = field(default_factory=list)
    seed: int | None = None
    object_db: str = ""
    provenance: dict[str, Any] = field(default_factory=dict)
    version: int = SCENE_SPEC_VERSION

    def __post_init__(self) -> None:
        if isinstance(self.table, dict):
            self.table = TableSpec(**self.table)
        self.objects = [PlacedObject(**o) if isinstance(o, dict) else o for o in self.objects]
        ids = [o.instance_id for o in self.objects]
        if any(i == 0 for i in ids):
            # 1-based instance ids in object order, as NOCS masks use them.
            for k, o in enumerate(self.objects, start=1):
                o.instance_id = k
        elif len(set(ids)) != len(ids):
            raise ValueError(f"SceneSpec {self.scene_id}: duplicate instance ids {ids}")

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SceneSpec:
        d = dict(d)
        version = d.get("version", SCENE_SPEC_VERSION)
        if version != SCENE_SPEC_VERSION:
            raise ValueError(f"SceneSpec version {version} is not supported (expected {SCENE_SPEC_VERSION})")
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"SceneSpec: unknown fields {sorted(unknown)}")
        return cls(**d)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write JSON atomically (temporary file in the same folder, then rename)."""
        path = Path(path)
        write_json_atomic(path, self.to_dict())
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SceneSpec:
        path = Path(path)
        d = read_json(path, "scene spec")
        try:
            return cls.from_dict(d)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{path}: {e}") from None
