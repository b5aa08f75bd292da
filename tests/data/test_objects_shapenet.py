"""ShapeNetCore v2 importer on a tiny fixture folder in the ShapeNet layout built here."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from data.conventions import SHAPENET_SYNSETS, rot_y
from data.objects import bowl, mug
from data.objects.build import union
from data.objects.materials import srgb_to_linear
from data.objects.shapenet import (
    SHELL_OFFSET,
    SIZE_PRIORS,
    find_models,
    handle_azimuth,
    import_shapenet,
    split_ids,
)

FAST_COACD = {"preprocess_mode": "off", "mcts_iterations": 30, "mcts_max_depth": 2, "mcts_nodes": 10,
              "resolution": 500}


def _write_shapenet_obj(root: Path, category: str, model_id: str, mesh: trimesh.Trimesh,
                        kd: tuple[float, float, float] | None) -> Path:
    """Write ``mesh`` normalised like ShapeNet v2 (box centred, unit diagonal), optional MTL colour."""
    d = root / SHAPENET_SYNSETS[category] / model_id / "models"
    d.mkdir(parents=True)
    m = mesh.copy()
    m.apply_translation(-m.bounds.mean(axis=0))
    m.apply_scale(1.0 / np.linalg.norm(m.extents))
    lines = ["mtllib model_normalized.mtl\n", "usemtl material_0\n"] if kd else []
    lines += [f"v {a:.6f} {b:.6f} {c:.6f}\n" for a, b, c in m.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in m.faces]
    (d / "model_normalized.obj").write_text("".join(lines))
    if kd:
        (d / "model_normalized.mtl").write_text(f"newmtl material_0\nKd {kd[0]} {kd[1]} {kd[2]}\n")
    return d / "model_normalized.obj"


@pytest.fixture(scope="module")
def fixture_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ShapeNetCore.v2")
    m = union(mug.generate(np.random.default_rng(11), 0).solids)
    T = np.eye(4)
    T[:3, :3] = rot_y(math.pi)  # handle from +x to -x: the importer must turn it back
    m.apply_transform(T)
    _write_shapenet_obj(root, "mug", "a1b2c3d4", m, kd=(0.8, 0.1, 0.1))
    b = union(bowl.generate(np.random.default_rng(12), 0).solids)
    b.update_faces(np.arange(len(b.faces)) >= 30)  # a hole: not watertight any more
    b.remove_unreferenced_vertices()
    assert not b.is_watertight
    _write_shapenet_obj(root, "bowl", "ffee0011", b, kd=None)
    return root


@pytest.mark.slow
def test_import_canonicalises_scales_and_decomposes(fixture_root, tmp_path):
    out = tmp_path / "db"
    db = import_shapenet(fixture_root, out, categories=("bowl", "mug"), seed=0, coacd_threshold=0.1,
                         max_hulls=10, coacd_options=FAST_COACD, progress=False)
    assert db.id == "shapenet-seed0"
    assert sum(n for s in db.summary().values() for n in s.values()) == 2
    m, b = db.get("mug", "a1b2c3d4"), db.get("bowl", "ffee0011")
    assert m.source == b.source == "shapenet"
    for model in (m, b):
        vis = model.visual_mesh()
        assert vis.is_watertight
        np.testing.assert_allclose(vis.bounds.mean(axis=0), 0.0, atol=2e-6)
        hulls = model.collision_meshes()
        assert 1 <= len(hulls) <= 10 and all(h.is_convex for h in hulls)
    # Real sizes from the prior (the bowl's shell remesh adds SHELL_OFFSET on each side).
    _, lo, hi = SIZE_PRIORS["mug"]
    assert lo <= m.extents[1] <= hi
    _, lo, hi = SIZE_PRIORS["bowl"]
    assert lo <= max(b.extents[0], b.extents[2]) <= hi + 2 * SHELL_OFFSET + 1e-6
    assert b.params["watertight_method"] == "shell" and m.params["watertight_method"] == "original"
    # The mug's handle, turned from -x back to +x, is its own part reaching the +x box face.
    assert m.params["handle_azimuth_deg"] == pytest.approx(180.0) or m.params["handle_azimuth_deg"] == pytest.approx(-180.0)
    handle = m.handle_mesh()
    assert handle is not None and handle.centroid[0] > 0.02
    assert handle.bounds[1, 0] == pytest.approx(m.extents[0] / 2, abs=1e-4)
    body = [p for p in m.visual_parts if p.role == "body"]
    assert body and np.allclose(body[0].material.base_color[:3], srgb_to_linear((0.8, 0.1, 0.1)), atol=0.01)
    # CoACD parts cover the surface up to its concavity threshold.
    pts, _ = m.surface_points(1000)
    import open3d as o3d

    hulls = trimesh.util.concatenate(m.collision_meshes())
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(hulls.vertices.astype(np.float32)), o3d.core.Tensor(hulls.faces.astype(np.uint32)))
    d = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    assert np.percentile(d, 95) < 0.006
    meta = json.loads((m.path / "meta.json").read_text())
    assert meta["symmetric"] is False and meta["class_id"] == 6
    # Rerun: resumes, keeps the finished models untouched.
    stamp = (m.path / "visual.obj").stat().st_mtime_ns
    db2 = import_shapenet(fixture_root, out, categories=("bowl", "mug"), seed=0, coacd_threshold=0.1,
                          max_hulls=10, coacd_options=FAST_COACD, progress=False)
    assert (db2.get("mug", "a1b2c3d4").path / "visual.obj").stat().st_mtime_ns == stamp


def test_find_models_and_bad_input(fixture_root, tmp_path):
    found = find_models(fixture_root, ("mug", "bowl"))
    assert [mid for mid, _ in found["mug"]] == ["a1b2c3d4"]
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "none")):
        find_models(tmp_path / "none", ("mug",))
    with pytest.raises(FileNotFoundError, match=SHAPENET_SYNSETS["can"]):
        find_models(fixture_root, ("can",))
    with pytest.raises(ValueError, match="plate"):
        find_models(fixture_root, ("plate",))
    broken = tmp_path / "broken"
    d = broken / SHAPENET_SYNSETS["can"] / "0000" / "models"
    d.mkdir(parents=True)
    (d / "model_normalized.obj").write_text("v 0 0 0\nv 1 0 0\n")  # no faces
    with pytest.raises(ValueError, match="model_normalized.obj"):
        import_shapenet(broken, tmp_path / "out", categories=("can",), progress=False)


def test_split_ids_is_deterministic_with_the_requested_fraction():
    ids = [f"{i:04x}" for i in range(40)]
    a = split_ids(ids, 0.25, np.random.default_rng([0, 6]))
    assert a == split_ids(ids, 0.25, np.random.default_rng([0, 6]))
    assert sum(s == "test" for s in a.values()) == 10
    assert a != split_ids(ids, 0.25, np.random.default_rng([1, 6]))
    with pytest.raises(ValueError, match="test_fraction"):
        split_ids(ids, 1.5, np.random.default_rng(0))


@pytest.mark.parametrize("deg, expected", [(92.0, 90.0), (200.0, 200.0), (-1.0, 0.0)])
def test_handle_azimuth_of_a_cylinder_with_a_bump(deg, expected):
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 2 * np.pi, 20000)
    y = rng.uniform(0, 0.1, 20000)
    cup = np.stack([0.04 * np.cos(a), y, 0.04 * np.sin(a)], axis=1)
    t = math.radians(deg)
    s = rng.uniform(0.045, 0.07, 800)
    bump = np.stack([s * math.cos(t), rng.uniform(0.03, 0.07, 800), s * math.sin(t)], axis=1)
    got = math.degrees(handle_azimuth(np.vstack([cup, bump]) + [0.3, 0, -0.2]))
    assert (got - expected + 180) % 360 - 180 == pytest.approx(0.0, abs=3.0)


def test_skip_failures_lists_the_bad_model(tmp_path):
    root = tmp_path / "sn"
    d = root / SHAPENET_SYNSETS["can"] / "0bad" / "models"
    d.mkdir(parents=True)
    (d / "model_normalized.obj").write_text("v 0 0 0\nv 1 0 0\n")
    db = import_shapenet(root, tmp_path / "out", categories=("can",), progress=False, skip_failures=True)
    assert len(db) == 0
    index = json.loads((tmp_path / "out" / "index.json").read_text())
    assert index["skipped"][0]["model_id"] == "0bad" and "model_normalized.obj" in index["skipped"][0]["reason"]
