"""Turn a generator's draft into a model folder: union, re-centring, files, metadata.

A generator (``bottle``, ``bowl``, ``can``, ``mug``) returns a :class:`ModelDraft` in its own
construction frame; :func:`write_model` makes the canonical model out of it:

1. the visual mesh is the boolean union (Manifold) of the draft's closed solids;
2. everything is translated so that the union's tight box is centred at the origin;
3. parts, textures, union, collision hulls, surface samples and ``meta.json`` are written
   into a temporary folder that is renamed into place last, so that a killed build leaves
   either a whole model or none.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import manifold3d
import numpy as np
import trimesh

from data.atomic import write_bytes_atomic, write_json_atomic
from data.conventions import category_id
from data.objects.decompose import hull_mesh
from data.objects.geometry import SurfaceMesh, load_obj, write_surface_obj, write_trimesh_obj
from data.objects.materials import png_bytes
from data.objects.model import META_VERSION, SURFACE_SAMPLES, Material, sample_surface, save_npy_atomic

DENSITY: dict[str, float] = {
    "bottle": 450.0,
    "bowl": 2300.0,
    "can": 700.0,
    "mug": 2300.0,
}
"""Effective densities (kg/m^3) applied to the visual mesh's volume.

Bowls and mugs are modelled with their real walls, so stoneware's ~2300 kg/m^3 gives real
masses (250-450 g). Bottles and cans are closed solids in the visual mesh; their effective
density stands for glass/PET walls plus some content (a 0.75 l wine bottle ~0.5 kg, a
0.33 l can ~0.25 kg: half full).
"""


@dataclass
class PartDraft:
    """A render part before writing: its mesh, role, material and optional texture image."""

    role: str
    mesh: SurfaceMesh
    material: Material
    texture: np.ndarray | None = None  # (H, W, 3) uint8 sRGB RGB


@dataclass
class ModelDraft:
    """What a generator produces (construction frame, metres, y up).

    ``solids``: closed meshes whose union is the visual mesh; ``hulls``: point sets whose
    convex hulls are the collision parts; ``params``: the JSON-able generator parameters;
    ``probes``: named points for checks (e.g. ``cavity``: inside a bowl's or mug's empty
    cavity, ``handle_hole``: in the hole of a mug's handle, ``wall``: inside the material).
    """

    category: str
    params: dict[str, Any]
    parts: list[PartDraft]
    solids: list[trimesh.Trimesh]
    hulls: list[np.ndarray]
    density: float | None = None
    probes: dict[str, list[list[float]]] = field(default_factory=dict)
    extra_meta: dict[str, Any] = field(default_factory=dict)


def weld(meshes: list[SurfaceMesh]) -> trimesh.Trimesh:
    """One welded mesh from render meshes that share boundary rings exactly."""
    verts = np.concatenate([m.vertices for m in meshes])
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    faces = np.concatenate([m.faces + o for m, o in zip(meshes, offsets, strict=True)])
    mesh = trimesh.Trimesh(verts, faces, process=False)
    mesh.merge_vertices()
    mesh.remove_unreferenced_vertices()
    return mesh


def union(solids: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Boolean union of closed meshes with Manifold (double precision)."""
    result = None
    for s in solids:
        if not s.is_watertight:
            raise ValueError(f"union: a solid with {len(s.faces)} faces is not watertight")
        m = manifold3d.Manifold(manifold3d.Mesh64(vert_properties=np.asarray(s.vertices, dtype=np.float64),
                                                  tri_verts=np.asarray(s.faces, dtype=np.uint32)))
        if m.status() != manifold3d.Error.NoError:
            raise ValueError(f"union: Manifold rejects a solid: {m.status()}")
        result = m if result is None else result + m
    out = result.to_mesh64()
    mesh = trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts, dtype=np.int64),
                           process=False)
    mesh.merge_vertices()
    return mesh


def _check_visual(mesh: trimesh.Trimesh, what: str) -> None:
    if not mesh.is_watertight:
        raise RuntimeError(f"{what}: visual mesh is not watertight")
    if not mesh.is_winding_consistent or mesh.volume <= 0:
        raise RuntimeError(f"{what}: visual mesh has inconsistent winding or non-positive volume")


def write_model(
    draft: ModelDraft,
    folder: Path,
    *,
    model_id: str,
    split: str,
    source: str = "procedural",
    provenance: dict[str, Any] | None = None,
    visual: trimesh.Trimesh | None = None,
) -> Path:
    """Write ``draft`` as the model folder ``folder`` (atomically: temp folder, then rename).

    ``visual`` overrides the union of ``draft.solids`` (the ShapeNet importer passes its own).
    Returns ``folder``.
    """
    folder = Path(folder)
    what = f"{draft.category}/{model_id}"
    if visual is None:
        visual = union(draft.solids)
        _check_visual(visual, what)
    lo, hi = visual.bounds
    centre = (lo + hi) / 2.0
    visual = visual.copy()
    visual.apply_translation(-centre)

    tmp = folder.parent / f".tmp-{folder.name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        write_trimesh_obj(tmp / "visual.obj", visual)
        # What was written (rounded to 1 um) is the model: extents and samples come from it.
        written = load_obj(tmp / "visual.obj", weld=False)
        if visual.is_watertight and not written.is_watertight:
            raise RuntimeError(f"{what}: visual mesh lost watertightness when written")
        extents = written.bounds[1] - written.bounds[0]

        parts_meta = []
        used: dict[str, int] = {}
        for part in draft.parts:
            k = used.get(part.role, 0)
            used[part.role] = k + 1
            name = part.role if k == 0 else f"{part.role}_{k}"
            mat = part.material
            if part.texture is not None:
                write_bytes_atomic(tmp / "textures" / f"{name}.png", png_bytes(part.texture))
                mat = replace(mat, texture=folder / "textures" / f"{name}.png")
                if part.mesh.uvs is None:
                    raise ValueError(f"{what}: textured part {name!r} has no UVs")
            write_surface_obj(tmp / "parts" / f"{name}.obj", part.mesh.transformed(-centre))
            parts_meta.append({"file": f"parts/{name}.obj", "role": part.role, "material": mat.to_json(folder)})

        collision = []
        for i, pts in enumerate(draft.hulls):
            # Hull of the points as written (1 um grid), so the file is exactly convex.
            hull = hull_mesh(np.round(np.asarray(pts, dtype=np.float64) - centre, 6))
            name = f"collision/{i:02d}.obj"
            write_trimesh_obj(tmp / name, hull)
            collision.append(name)

        save_npy_atomic(tmp / f"surface_{SURFACE_SAMPLES}.npy", sample_surface(written, SURFACE_SAMPLES))
        volume = float(written.volume)
        density = draft.density if draft.density is not None else DENSITY[draft.category]
        meta = {
            "format_version": META_VERSION,
            "category": draft.category,
            "class_id": category_id(draft.category),
            "model_id": model_id,
            "split": split,
            "source": source,
            "extents": [round(float(e), 6) for e in extents],
            "diag": round(float(np.linalg.norm(extents)), 6),
            "symmetric": draft.category in ("bottle", "bowl", "can"),
            "symmetry": "y-axis" if draft.category in ("bottle", "bowl", "can") else "none (handle along +x)",
            "volume": round(volume, 12),
            "density": density,
            "mass": round(volume * density, 6),
            "watertight": bool(written.is_watertight),
            "params": draft.params,
            "probes": {k: np.round(np.asarray(v, dtype=np.float64) - centre, 6).tolist()
                       for k, v in draft.probes.items()},
            "provenance": provenance or {},
            "files": {"visual": "visual.obj", "parts": parts_meta, "collision": collision,
                      "surface": f"surface_{SURFACE_SAMPLES}.npy"},
            **draft.extra_meta,
        }
        write_json_atomic(tmp / "meta.json", meta)
        _make_readable(tmp)
        if folder.exists():  # a stale model: move it aside atomically, then drop it
            trash = folder.parent / f".old-{folder.name}-{os.getpid()}"
            os.replace(folder, trash)
            shutil.rmtree(trash, ignore_errors=True)
        os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def _make_readable(root: Path) -> None:
    """Temporary files are created private (0600); a database is meant to be shared."""
    for p in [root, *root.rglob("*")]:
        os.chmod(p, 0o755 if p.is_dir() else 0o644)
