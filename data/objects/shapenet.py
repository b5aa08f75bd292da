"""Import ShapeNetCore v2 models into an object database of the same form as the procedural one.

Input layout: ``<root>/<synset>/<model_id>/models/model_normalized.obj`` (synsets in
:data:`data.conventions.SHAPENET_SYNSETS`: 02876657 bottle, 02880940 bowl, 02946921 can,
03797390 mug). Per model:

* **Orientation.** ShapeNetCore v2 ``model_normalized`` meshes are already y-up and
  consistently aligned within a category, which is the NOCS canonical orientation, so no
  rotation is applied — except for mugs, whose handle is turned onto canonical +x
  (:data:`~data.conventions.MUG_HANDLE_AXIS`): the handle azimuth is the direction in
  which the surface reaches farthest from the cup's axis, snapped to the nearest multiple
  of 90 degrees when within 10 degrees of one (ShapeNet is axis-aligned).
* **Size.** v2 models are normalised to a unit box diagonal; each is scaled to a real size
  drawn uniformly (seeded per model) from :data:`SIZE_PRIORS` (height for bottles, cans and
  mugs; rim width for bowls), then re-centred at its tight box centre.
* **Watertight visual mesh.** Vertices are welded and small holes filled; a mesh still not
  watertight is remeshed as the ``SHELL_OFFSET``-thick shell around its surface (a level
  set of the unsigned distance, Manifold's marching tetrahedra), which is closed by
  construction. ``meta.json`` records which (``watertight_method``).
* **Render parts.** One ``body`` part per source sub-mesh with its material colour (and
  texture when the OBJ has one); for mugs the faces outside the cup's radius on the
  handle side form the ``handle`` part.
* **Collision.** CoACD on the watertight mesh (seeded, so reproducible).
* **Split.** Per category, sorted ids shuffled with the seed; the first
  ``round(n * test_fraction)`` are test models (default fractions: the thesis's).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from data.atomic import write_json_atomic
from data.conventions import SHAPENET_SYNSETS, TABLETOP_CATEGORIES, category_id
from data.objects import materials as M
from data.objects.build import ModelDraft, PartDraft, write_model
from data.objects.database import (
    INDEX_VERSION,
    THESIS_COUNTS,
    ObjectDatabase,
    _progress,
    build_lock,
    remove_leftovers,
)
from data.objects.geometry import SurfaceMesh
from data.objects.model import Material

IMPORTER_VERSION = 1
SIZE_PRIORS: dict[str, tuple[str, float, float]] = {
    "bottle": ("height", 0.15, 0.35),
    "bowl": ("width", 0.12, 0.24),
    "can": ("height", 0.09, 0.17),
    "mug": ("height", 0.08, 0.12),
}
"""Real-size prior per category: (dimension, min, max) in metres; "height" is the y extent,
"width" the larger of the x and z extents."""

DEFAULT_TEST_FRACTION: dict[str, float] = {c: te / (tr + te) for c, (tr, te) in THESIS_COUNTS.items()}
SHELL_OFFSET = 0.0015
"""Half thickness (m) of the shell a non-watertight mesh is remeshed into."""


# --------------------------------------------------------------------------- discovery


def find_models(shapenet_root: Path, categories: Iterable[str]) -> dict[str, list[tuple[str, Path]]]:
    """``{category: [(model_id, obj_path), ...]}`` sorted by id; errors name missing folders."""
    shapenet_root = Path(shapenet_root)
    if not shapenet_root.is_dir():
        raise FileNotFoundError(f"ShapeNet folder {shapenet_root} does not exist")
    out = {}
    for cat in categories:
        if cat not in TABLETOP_CATEGORIES:
            raise ValueError(f"unknown category {cat!r}; expected one of {TABLETOP_CATEGORIES}")
        syn = shapenet_root / SHAPENET_SYNSETS[cat]
        if not syn.is_dir():
            raise FileNotFoundError(f"ShapeNet folder {shapenet_root} has no {cat} synset folder {syn}")
        models = []
        for d in sorted(syn.iterdir()):
            obj = d / "models" / "model_normalized.obj"
            if obj.is_file():
                models.append((d.name, obj))
        if not models:
            raise FileNotFoundError(f"{syn} holds no <model_id>/models/model_normalized.obj")
        out[cat] = models
    return out


def split_ids(ids: list[str], test_fraction: float, rng: np.random.Generator) -> dict[str, str]:
    """Deterministic train/test assignment of sorted ids."""
    if not 0.0 <= test_fraction <= 1.0:
        raise ValueError(f"test_fraction must lie in [0, 1], got {test_fraction!r}")
    order = rng.permutation(len(ids))
    n_test = int(round(len(ids) * test_fraction))
    test = {ids[i] for i in order[:n_test]}
    return {i: ("test" if i in test else "train") for i in ids}


# --------------------------------------------------------------------------- geometry


def load_submeshes(obj: Path) -> list[trimesh.Trimesh]:
    """The sub-meshes of an OBJ with their visuals (materials kept when present)."""
    try:
        loaded = trimesh.load(obj, process=False)
    except Exception as e:  # trimesh raises many types for broken files
        raise ValueError(f"cannot read mesh {obj}: {e}") from None
    meshes = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
    meshes = [m for m in meshes if isinstance(m, trimesh.Trimesh) and len(m.faces) > 0]
    if not meshes:
        raise ValueError(f"mesh file {obj} holds no triangles")
    return meshes


def handle_azimuth(points: np.ndarray) -> float:
    """Azimuth (radians, from +x towards +z) in which a mug's surface reaches farthest out.

    The cup's axis is taken at the median x, z of the points (the handle is a small part of
    the surface), distances are binned by azimuth in 5 degree bins.
    """
    c = np.median(points[:, [0, 2]], axis=0)
    d = points[:, [0, 2]] - c
    az = np.arctan2(d[:, 1], d[:, 0])
    r = np.linalg.norm(d, axis=1)
    bins = ((az + np.pi) / (2 * np.pi) * 72).astype(int) % 72
    reach = np.zeros(72)
    np.maximum.at(reach, bins, r)
    k = int(np.argmax(reach))
    sel = bins == k
    a = float(np.arctan2(np.sum(d[sel, 1] * r[sel]), np.sum(d[sel, 0] * r[sel])))
    snapped = round(a / (np.pi / 2)) * (np.pi / 2)
    return snapped if abs(a - snapped) < math.radians(10) else a


def rotation_y(angle: float) -> np.ndarray:
    """4x4 rotation about +y taking azimuth ``angle`` (from +x towards +z) to 0."""
    # A rotation about y by +angle maps +x to (cos, 0, -sin): azimuth -angle in our convention.
    from data.conventions import rot_y

    T = np.eye(4)
    T[:3, :3] = rot_y(angle)
    return T


def make_watertight(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, str]:
    """A closed version of ``mesh`` and how it was obtained ("original", "repaired", "shell")."""
    m = trimesh.Trimesh(mesh.vertices.copy(), mesh.faces.copy(), process=True)
    if m.is_watertight and m.is_winding_consistent:
        if m.volume < 0:
            m.invert()
        return m, "original"
    m.merge_vertices(digits_vertex=6)
    trimesh.repair.fix_winding(m)
    trimesh.repair.fill_holes(m)
    if m.is_watertight and m.is_winding_consistent:
        if m.volume < 0:
            m.invert()
        return m, "repaired"
    return shell_remesh(mesh, SHELL_OFFSET), "shell"


def shell_remesh(mesh: trimesh.Trimesh, offset: float, edge: float | None = None) -> trimesh.Trimesh:
    """Closed mesh of the points within ``offset`` of ``mesh``'s surface (any input works).

    The unsigned distance is sampled on a grid (Open3D) and its ``offset`` level set is
    extracted with Manifold's marching tetrahedra, which yields a manifold by construction.
    """
    import manifold3d
    import open3d as o3d

    edge = edge or offset / 0.75
    lo, hi = mesh.bounds[0] - 2 * offset - 2 * edge, mesh.bounds[1] + 2 * offset + 2 * edge
    n = np.ceil((hi - lo) / edge).astype(int) + 1
    axes = [lo[i] + edge * np.arange(n[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    dist = scene.compute_distance(o3d.core.Tensor(grid)).numpy().reshape(*n)
    field = (offset - dist).ravel().tolist()  # positive inside the shell; a flat list: fast scalar reads
    nx, ny, nz = (int(k) for k in n)
    sy, sx = nz, ny * nz
    x0, y0, z0 = (float(c) for c in lo)
    inv = 1.0 / edge

    def sdf(x: float, y: float, z: float) -> float:
        # Trilinear interpolation in plain Python: Manifold calls this per grid point.
        u, v, w = (x - x0) * inv, (y - y0) * inv, (z - z0) * inv
        i, j, k = min(max(int(u), 0), nx - 2), min(max(int(v), 0), ny - 2), min(max(int(w), 0), nz - 2)
        fu, fv, fw = min(max(u - i, 0.0), 1.0), min(max(v - j, 0.0), 1.0), min(max(w - k, 0.0), 1.0)
        b = i * sx + j * sy + k
        c00 = field[b] * (1 - fw) + field[b + 1] * fw
        c01 = field[b + sy] * (1 - fw) + field[b + sy + 1] * fw
        c10 = field[b + sx] * (1 - fw) + field[b + sx + 1] * fw
        c11 = field[b + sx + sy] * (1 - fw) + field[b + sx + sy + 1] * fw
        return (c00 * (1 - fv) + c01 * fv) * (1 - fu) + (c10 * (1 - fv) + c11 * fv) * fu

    man = manifold3d.Manifold.level_set(sdf, [*lo, *hi], edge).simplify(0.2 * edge)
    out = man.to_mesh64() if hasattr(man, "to_mesh64") else man.to_mesh()
    result = trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=False)
    if len(result.faces) == 0 or not result.is_watertight:
        raise RuntimeError(f"shell_remesh: the level set is not watertight ({len(result.faces)} faces)")
    return result


def split_mug_handle(mug: trimesh.Trimesh, part: trimesh.Trimesh | None = None) -> np.ndarray:
    """(F,) bool: faces of ``part`` (default: ``mug``) that belong to the handle of ``mug``.

    ``mug`` is canonical (handle towards +x). The cup radius at each height is measured on
    the side away from the handle (x below the axis); faces on the +x side whose centroids
    lie beyond that radius plus 2 mm are handle.
    """
    part = mug if part is None else part
    v = np.asarray(mug.sample(20000, seed=0))  # area-uniform: dense handle meshes do not bias the axis
    axis_xz = np.array([np.median(v[:, 0]), np.median(v[:, 2])])
    y_bins = np.linspace(v[:, 1].min(), v[:, 1].max(), 21)
    r_all = np.linalg.norm(v[:, [0, 2]] - axis_xz, axis=1)
    back = v[:, 0] < axis_xz[0]
    idx = np.clip(np.digitize(v[:, 1], y_bins) - 1, 0, 19)
    radius = np.zeros(20)
    np.maximum.at(radius, idx[back], r_all[back])
    radius = np.maximum(radius, 0.5 * radius.max())  # bins the back side barely reaches
    cen = part.triangles_center
    ci = np.clip(np.digitize(cen[:, 1], y_bins) - 1, 0, 19)
    rc = np.linalg.norm(cen[:, [0, 2]] - axis_xz, axis=1)
    return (cen[:, 0] > axis_xz[0]) & (rc > radius[ci] + 0.002)


def _part_material(mesh: trimesh.Trimesh) -> tuple[Material, np.ndarray | None, np.ndarray | None]:
    """Material, optional texture image (H, W, 3 uint8) and UVs of a loaded sub-mesh."""
    vis = mesh.visual
    rgb, image, uv = (0.7, 0.7, 0.7), None, None
    mat = getattr(vis, "material", None)
    if getattr(vis, "kind", None) == "texture" and getattr(vis, "uv", None) is not None and mat is not None:
        img = getattr(mat, "image", None)
        if img is not None:
            image = np.asarray(img.convert("RGB"))
            uv = np.asarray(vis.uv, dtype=np.float64)
            rgb = (1.0, 1.0, 1.0)
    if image is None and mat is not None:
        col = getattr(mat, "main_color", None)
        if col is not None:
            rgb = tuple(float(c) / 255.0 for c in np.asarray(col)[:3])
    elif image is None and getattr(vis, "kind", None) == "face":
        rgb = tuple(np.asarray(vis.face_colors)[:, :3].mean(axis=0) / 255.0)
    return M.material(rgb, 0.5, 0.0), image, uv


def _surface(mesh: trimesh.Trimesh, faces: np.ndarray, uv: np.ndarray | None) -> SurfaceMesh:
    sub = trimesh.Trimesh(mesh.vertices, mesh.faces[faces], process=False)
    used = np.unique(sub.faces)
    remap = -np.ones(len(mesh.vertices), dtype=np.int64)
    remap[used] = np.arange(len(used))
    normals = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).vertex_normals[used]
    return SurfaceMesh(mesh.vertices[used], normals, None if uv is None else np.clip(uv[used] % 1.0, 0, 1),
                       remap[sub.faces])


def coacd_hulls(mesh: trimesh.Trimesh, *, threshold: float, max_hulls: int, seed: int,
                options: Mapping[str, Any] | None = None) -> list[np.ndarray]:
    """Convex parts (point sets) of a closed mesh by CoACD (``options``: more ``run_coacd`` keywords)."""
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32)),
                            threshold=threshold, max_convex_hull=max_hulls, seed=seed, **dict(options or {}))
    return [np.asarray(v, dtype=np.float64) for v, _ in parts if len(v) >= 4]


# --------------------------------------------------------------------------- import


def canonical_draft(category: str, obj: Path, target: float, *, coacd_threshold: float, max_hulls: int,
                    seed: int, coacd_options: Mapping[str, Any] | None = None) -> tuple[ModelDraft, trimesh.Trimesh]:
    """The draft and watertight visual mesh of one ShapeNet model, at its real size."""
    subs = load_submeshes(obj)
    whole = trimesh.util.concatenate([trimesh.Trimesh(m.vertices, m.faces, process=False) for m in subs])
    T = np.eye(4)
    angle = 0.0
    if category == "mug":
        angle = handle_azimuth(np.asarray(whole.sample(20000, seed=seed)))
        T = rotation_y(angle)
    ext = whole.bounds[1] - whole.bounds[0]
    dim = SIZE_PRIORS[category][0]
    current = ext[1] if dim == "height" else max(ext[0], ext[2])
    if not current > 0:
        raise ValueError(f"{obj}: degenerate mesh (zero {dim})")
    S = np.diag([target / current] * 3 + [1.0])
    T = S @ T
    for m in subs:
        m.apply_transform(T)
    whole.apply_transform(T)
    visual, method = make_watertight(whole)

    parts = []
    for m in subs:
        mat, image, uv = _part_material(m)
        faces = np.arange(len(m.faces))
        if category == "mug":
            handle = split_mug_handle(whole, m)
            for role, sel in (("body", faces[~handle]), ("handle", faces[handle])):
                if len(sel):
                    parts.append(PartDraft(role, _surface(m, sel, uv), mat, image))
        else:
            parts.append(PartDraft("body", _surface(m, faces, uv), mat, image))
    if category == "mug" and not any(p.role == "handle" for p in parts):
        raise ValueError(f"{obj}: no handle found on this mug")
    hulls = coacd_hulls(visual, threshold=coacd_threshold, max_hulls=max_hulls, seed=seed, options=coacd_options)
    params = {"shapenet_synset": SHAPENET_SYNSETS[category], "size_dimension": dim, "size": round(float(target), 6),
              "scale": round(float(target / current), 6), "handle_azimuth_deg": round(math.degrees(angle), 3),
              "watertight_method": method}
    return ModelDraft(category, params, parts, [], hulls), visual


def import_shapenet(
    shapenet_root: str | os.PathLike[str],
    out_root: str | os.PathLike[str],
    *,
    categories: Iterable[str] = TABLETOP_CATEGORIES,
    test_fraction: float | Mapping[str, float] | None = None,
    seed: int = 0,
    sizes: Mapping[str, tuple[str, float, float]] = SIZE_PRIORS,
    coacd_threshold: float = 0.05,
    max_hulls: int = 32,
    coacd_options: Mapping[str, Any] | None = None,
    progress: bool = True,
    workers: int = 1,
    skip_failures: bool = False,
) -> ObjectDatabase:
    """Build an object database in ``out_root`` from a ShapeNetCore v2 folder (see module doc).

    ``test_fraction``: one fraction or one per category (default: the thesis's); ``sizes``:
    the real-size prior (:data:`SIZE_PRIORS`); ``coacd_threshold`` / ``max_hulls`` /
    ``coacd_options``: CoACD's concavity threshold, part budget and further keywords;
    ``workers`` processes; ``skip_failures``: leave out models that cannot be imported (a
    mesh without triangles, a mug without a detectable handle) and list them under
    ``skipped`` in ``index.json`` instead of raising.
    Resumable like the procedural build: finished models with the same provenance are kept;
    ``index.json`` is written last.
    """
    out_root = Path(out_root)
    categories = tuple(categories)
    found = find_models(Path(shapenet_root), categories)
    for cat in categories:
        if cat not in sizes:
            raise ValueError(f"sizes has no prior for category {cat!r}")
        dim, lo, hi = sizes[cat]
        if dim not in ("height", "width") or not 0 < lo <= hi:
            raise ValueError(f"sizes[{cat!r}] must be ('height'|'width', min > 0, max >= min), got {sizes[cat]!r}")
    with build_lock(out_root):
        _import_unlocked(found, out_root, test_fraction=test_fraction, seed=seed, sizes=sizes,
                         coacd_threshold=coacd_threshold, max_hulls=max_hulls, coacd_options=coacd_options,
                         progress=progress, workers=workers, skip_failures=skip_failures)
    return ObjectDatabase.open(out_root)


def _import_one(job: tuple) -> tuple[str, str | None]:
    """Import one model unless finished; returns (model_id, error message or None)."""
    cat, model_id, obj, split, target, prov, folder, coacd_threshold, max_hulls, seed, coacd_options, skip = job
    if _finished(folder, prov, split):
        return model_id, None
    try:
        draft, visual = canonical_draft(cat, obj, target, coacd_threshold=coacd_threshold, max_hulls=max_hulls,
                                        seed=seed, coacd_options=coacd_options)
        write_model(draft, folder, model_id=model_id, split=split, source="shapenet", provenance=prov,
                    visual=visual)
    except (ValueError, RuntimeError) as e:
        if not skip:
            raise
        return model_id, f"{type(e).__name__}: {e}"
    return model_id, None


def _import_unlocked(found: dict[str, list[tuple[str, Path]]], out_root: Path, *, test_fraction, seed: int,
                     sizes, coacd_threshold: float, max_hulls: int, coacd_options, progress: bool,
                     workers: int, skip_failures: bool) -> None:
    index_file = out_root / "index.json"
    if index_file.exists():
        index_file.unlink()
    remove_leftovers(out_root)
    jobs = []
    for cat, models in found.items():
        frac = (DEFAULT_TEST_FRACTION[cat] if test_fraction is None else
                test_fraction[cat] if isinstance(test_fraction, Mapping) else float(test_fraction))
        cid = category_id(cat)
        splits = split_ids([m for m, _ in models], frac, np.random.default_rng([seed, cid, 104729]))
        for k, (model_id, obj) in enumerate(models):
            dim, lo, hi = sizes[cat]
            target = float(np.random.default_rng([seed, cid, k, 15485863]).uniform(lo, hi))
            prov = {"generator": "shapenet", "importer_version": IMPORTER_VERSION, "seed": seed,
                    "source_file": str(obj.resolve()), "size": round(target, 6), "coacd_threshold": coacd_threshold,
                    "max_hulls": max_hulls, "coacd_options": dict(coacd_options or {})}
            jobs.append((cat, model_id, obj, splits[model_id], target, prov, out_root / cat / model_id,
                         coacd_threshold, max_hulls, seed, dict(coacd_options or {}), skip_failures))
    bar = _progress(len(jobs), progress)
    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers) as ex:
            results = []
            for r in ex.map(_import_one, jobs):
                results.append(r)
                bar.update(1)
    else:
        results = []
        for job in jobs:
            results.append(_import_one(job))
            bar.update(1)
    bar.close()
    entries, skipped, counts = [], [], {}
    for job, (model_id, err) in zip(jobs, results, strict=True):
        cat, split = job[0], job[3]
        if err is not None:
            skipped.append({"category": cat, "model_id": model_id, "reason": err})
            continue
        entries.append({"category": cat, "model_id": model_id, "split": split, "path": f"{cat}/{model_id}"})
        c = counts.setdefault(cat, [0, 0])
        c[0 if split == "train" else 1] += 1
    index = {"version": INDEX_VERSION, "id": f"shapenet-seed{seed}", "source": "shapenet", "seed": seed,
             "importer_version": IMPORTER_VERSION, "counts": counts, "models": entries, "skipped": skipped}
    write_json_atomic(index_file, index)


def _finished(folder: Path, provenance: dict[str, Any], split: str) -> bool:
    from data.jsonio import read_json

    try:
        meta = read_json(folder / "meta.json", "object model metadata")
    except (OSError, ValueError):
        return False
    return meta.get("provenance") == provenance and meta.get("split") == split
