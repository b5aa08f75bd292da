"""``ObjectModel``: one CAD model of the database, read from its folder's ``meta.json``.

A model folder holds (paths relative to it)::

    meta.json              category, class_id, model_id, split, extents, symmetry, mass, params, files
    visual.obj             ONE watertight mesh (union of the parts), canonical frame, metres
    parts/<role>.obj       render parts with normals and UVs (body, handle, cap, label, ...)
    textures/<role>.png    optional base-colour textures (sRGB-encoded PNG) of those parts
    collision/NN.obj       convex pieces for PhysX, canonical frame, metres
    surface_4096.npy       (4096, 6) float32 surface samples of visual.obj: xyz, outward normal

Canonical frame (NOCS, see :mod:`data.conventions`): y up, origin at the centre of the tight
axis-aligned box, metres; a mug's handle points along +x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from data.atomic import write_atomic
from data.conventions import TABLETOP_CATEGORIES, category_id
from data.jsonio import read_json

META_VERSION = 1
SURFACE_SAMPLES = 4096
"""Number of surface samples precomputed at build time."""

_MESH_CACHE: dict[str, trimesh.Trimesh] = {}
"""Visual meshes by path, modification time and size (per process)."""


@dataclass(frozen=True)
class Material:
    """Physically based material of a render part for SAPIEN.

    ``base_color`` linear RGBA in [0, 1]; ``roughness``, ``metallic`` in [0, 1]; ``texture``
    an optional base-colour PNG (sRGB-encoded, multiplied by ``base_color``); the part's
    mesh then carries UVs (OBJ convention, v = 0 at the image's bottom row).
    """

    base_color: tuple[float, float, float, float]
    roughness: float
    metallic: float
    texture: Path | None = None

    def __post_init__(self) -> None:
        if len(self.base_color) != 4 or not all(0.0 <= float(c) <= 1.0 for c in self.base_color):
            raise ValueError(f"Material.base_color must be 4 values in [0, 1], got {self.base_color!r}")
        for name in ("roughness", "metallic"):
            v = float(getattr(self, name))
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"Material.{name} must lie in [0, 1], got {v!r}")

    def to_json(self, folder: Path) -> dict[str, Any]:
        return {
            "base_color": [round(float(c), 6) for c in self.base_color],
            "roughness": round(float(self.roughness), 6),
            "metallic": round(float(self.metallic), 6),
            "texture": None if self.texture is None else Path(self.texture).relative_to(folder).as_posix(),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any], folder: Path) -> Material:
        tex = d.get("texture")
        return cls(tuple(float(c) for c in d["base_color"]), float(d["roughness"]), float(d["metallic"]),
                   None if tex is None else folder / tex)


@dataclass(frozen=True)
class VisualPart:
    """A render part: ``file`` (OBJ, canonical frame, metres), its ``role`` and material.

    Roles used: ``body``, ``interior``, ``handle`` (mugs), ``cap``, ``label``, ``lid``,
    ``bottom``, ``tab``. Parts may overlap each other; together they cover the visual mesh.
    """

    file: Path
    role: str
    material: Material


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """One model of the object database (see the module docstring for the folder layout).

    Compared and hashed by identity: the database holds one instance per model.
    """

    category: str
    model_id: str
    split: str
    path: Path
    extents: np.ndarray
    mass: float
    visual_parts: tuple[VisualPart, ...]
    collision_parts: tuple[Path, ...]
    source: str
    params: dict = field(default_factory=dict)

    # ----------------------------------------------------------------- derived values

    @property
    def class_id(self) -> int:
        """NOCS class id of the category."""
        return category_id(self.category)

    @property
    def diag(self) -> float:
        """Length of the box diagonal (metres): the NOCS normalisation scale."""
        return float(np.linalg.norm(self.extents))

    @property
    def symmetric(self) -> bool:
        """Category-level symmetry about canonical y (bottle, bowl, can; not mug)."""
        return self.category in ("bottle", "bowl", "can")

    @property
    def visual_file(self) -> Path:
        """The watertight union mesh."""
        return self.path / "visual.obj"

    # ----------------------------------------------------------------- meshes

    def visual_mesh(self) -> trimesh.Trimesh:
        """The watertight visual mesh (canonical frame, metres); a copy of a per-process cache."""
        try:
            st = self.visual_file.stat()
        except FileNotFoundError:
            raise FileNotFoundError(f"visual mesh {self.visual_file} of {self.category}/{self.model_id} is missing") from None
        key = f"{self.visual_file}:{st.st_mtime_ns}:{st.st_size}"  # a rebuilt model is not served stale
        if key not in _MESH_CACHE:
            from data.objects.geometry import load_obj

            _MESH_CACHE[key] = load_obj(self.visual_file, weld=False)
        return _MESH_CACHE[key].copy()

    def collision_meshes(self) -> list[trimesh.Trimesh]:
        """The convex collision pieces (canonical frame, metres)."""
        from data.objects.geometry import load_obj

        return [load_obj(p, weld=False) for p in self.collision_parts]

    def parts(self, role: str) -> list[VisualPart]:
        """Render parts with the given role."""
        return [p for p in self.visual_parts if p.role == role]

    def handle_mesh(self) -> trimesh.Trimesh | None:
        """A mug's handle part (canonical frame, metres); None for other models."""
        from data.objects.geometry import load_obj

        handles = self.parts("handle")
        if not handles:
            return None
        meshes = [load_obj(p.file) for p in handles]
        return meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)

    def volume(self) -> float:
        """Volume (m^3) of the visual mesh."""
        return float(self.visual_mesh().volume)

    def surface_points(self, n: int = SURFACE_SAMPLES) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) points uniform over the visual surface and their (n, 3) outward unit normals.

        Deterministic for a given mesh and ``n``; cached as ``surface_<n>.npy`` in the model
        folder (float32, xyz then normal).
        """
        if n <= 0:
            raise ValueError(f"surface_points: n must be positive, got {n}")
        cache = self.path / f"surface_{n}.npy"
        if cache.is_file():
            try:
                arr = np.load(cache)
                if arr.shape == (n, 6):
                    return arr[:, :3].astype(np.float64), arr[:, 3:].astype(np.float64)
            except (OSError, ValueError):
                pass  # a damaged cache is recomputed below
        arr = sample_surface(self.visual_mesh(), n)
        try:
            save_npy_atomic(cache, arr)
        except OSError:
            pass  # read-only database: the samples are still returned
        return arr[:, :3].astype(np.float64), arr[:, 3:].astype(np.float64)

    # ----------------------------------------------------------------- metadata

    @classmethod
    def from_folder(cls, folder: str | Path) -> ObjectModel:
        """Read a model from ``folder/meta.json``; errors name the file and the field."""
        folder = Path(folder).resolve()
        meta_file = folder / "meta.json"
        meta = read_json(meta_file, "object model metadata")
        try:
            category = str(meta["category"])
            if category not in TABLETOP_CATEGORIES:
                raise ValueError(f"{meta_file}: unknown category {category!r}; expected one of {TABLETOP_CATEGORIES}")
            files = meta["files"]
            parts = tuple(
                VisualPart(folder / p["file"], str(p["role"]), Material.from_json(p["material"], folder))
                for p in files["parts"]
            )
            extents = np.asarray(meta["extents"], dtype=np.float64)
            if extents.shape != (3,) or not np.all(np.isfinite(extents)) or np.any(extents <= 0):
                raise ValueError(f"{meta_file}: field 'extents' must be 3 positive numbers, got {meta['extents']!r}")
            mass = float(meta["mass"])
            if not math.isfinite(mass) or mass <= 0:
                raise ValueError(f"{meta_file}: field 'mass' must be positive, got {meta['mass']!r}")
            split = str(meta["split"])
            if split not in ("train", "test"):
                raise ValueError(f"{meta_file}: field 'split' must be 'train' or 'test', got {split!r}")
            model = cls(
                category=category,
                model_id=str(meta["model_id"]),
                split=split,
                path=folder,
                extents=extents,
                mass=mass,
                visual_parts=parts,
                collision_parts=tuple(folder / p for p in files["collision"]),
                source=str(meta["source"]),
                params=dict(meta.get("params", {})),
            )
        except KeyError as e:
            raise ValueError(f"{meta_file}: missing field {e.args[0]!r}") from None
        for f in (model.visual_file, *(p.file for p in parts), *model.collision_parts):
            if not f.is_file():
                raise FileNotFoundError(f"{meta_file}: listed file {f} does not exist")
        return model


def sample_surface(mesh: trimesh.Trimesh, n: int, seed: int = 0) -> np.ndarray:
    """(n, 6) float32: area-uniform surface samples of ``mesh`` and their face normals."""
    points, face_index = trimesh.sample.sample_surface(mesh, n, seed=seed)
    normals = mesh.face_normals[face_index]
    return np.hstack([points, normals]).astype(np.float32)


def save_npy_atomic(path: Path, arr: np.ndarray) -> Path:
    """Write ``arr`` as ``.npy`` atomically (``.npy`` has no timestamps: reproducible bytes)."""

    def _write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.save(f, arr)

    return write_atomic(path, _write)
