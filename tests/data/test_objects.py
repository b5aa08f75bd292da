"""Object database: generators, meshes, collision parts, database build/open, CLI."""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from data.conventions import MUG_HANDLE_AXIS, TABLETOP_CATEGORIES
from data.objects import THESIS_COUNTS, ObjectDatabase
from data.objects.database import plan_procedural, scale_counts
from data.objects.decompose import greedy_bands, hull_excess_2d, inside_hulls
from data.objects.geometry import revolve, sweep_tube

SMALL = {"bottle": (4, 2), "bowl": (4, 2), "can": (4, 2), "mug": (4, 2)}
SIZE_RANGES = {  # (min, max) metres of the y extent (height) / of the x-z extent
    "bottle": ((0.15, 0.35), (0.025, 0.12)),
    "bowl": ((0.03, 0.11), (0.10, 0.26)),
    "can": ((0.07, 0.18), (0.05, 0.11)),
    "mug": ((0.08, 0.12), (0.06, 0.15)),
}


@pytest.fixture(scope="module")
def db(tmp_path_factory) -> ObjectDatabase:
    return ObjectDatabase.build_procedural(tmp_path_factory.mktemp("objdb"), seed=3, counts=SMALL, progress=False)


def _in_any_hull_oracle(points: np.ndarray, hulls: list[trimesh.Trimesh], eps: float = 1e-9) -> np.ndarray:
    """Independent inside test: Qhull's facet planes of each hull's vertices."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    inside = np.zeros(len(points), dtype=bool)
    for h in hulls:
        eq = ConvexHull(h.vertices).equations
        inside |= np.all(points @ eq[:, :3].T + eq[:, 3] <= eps, axis=1)
    return inside


class _Scene:
    """Independent inside/ray oracle for a mesh: Open3D's Embree ray casting."""

    def __init__(self, mesh: trimesh.Trimesh):
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                                 o3d.core.Tensor(mesh.faces.astype(np.uint32)))

    def contains(self, points) -> np.ndarray:
        pts = self._o3d.core.Tensor(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        return self.scene.compute_occupancy(pts).numpy().astype(bool)

    def distance(self, points) -> np.ndarray:
        pts = self._o3d.core.Tensor(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        return self.scene.compute_distance(pts).numpy()

    def hits(self, origin, direction) -> bool:
        ray = np.concatenate([np.asarray(origin, float), np.asarray(direction, float)]).astype(np.float32)
        t = self.scene.cast_rays(self._o3d.core.Tensor(ray[None]))["t_hit"].numpy()[0]
        return bool(np.isfinite(t))


def _tree_digest(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


# --------------------------------------------------------------------------- primitives


def test_revolve_cylinder_matches_inscribed_prism_volume_and_is_closed():
    r, h, n = 0.03, 0.1, 48
    mesh = revolve(np.array([[0, 0], [r, 0], [r, h], [0, h]]), n)
    g = mesh.geometry()
    assert g.is_watertight and g.is_winding_consistent
    prism = 0.5 * n * r * r * math.sin(2 * math.pi / n) * h  # area of the inscribed n-gon times h
    assert g.volume == pytest.approx(prism, rel=1e-9)
    centre = np.array([0.0, h / 2, 0.0])
    assert np.all(np.einsum("ij,ij->i", mesh.normals, mesh.vertices - centre) > 0)  # normals point outward
    assert mesh.uvs.min() >= 0 and mesh.uvs.max() <= 1


def test_revolve_rejects_clockwise_profile_and_off_axis_ends():
    with pytest.raises(ValueError, match="counter-clockwise"):
        revolve(np.array([[0, 0.1], [0.03, 0.1], [0.03, 0.0], [0, 0]]))
    with pytest.raises(ValueError, match="axis"):
        revolve(np.array([[0.01, 0], [0.03, 0], [0.03, 0.1], [0, 0.1]]))


def test_sweep_tube_volume_follows_pappus():
    a, b, R = 0.004, 0.006, 0.03
    t = np.linspace(np.pi / 2, -np.pi / 2, 65)
    path = np.stack([R * np.cos(t), R * np.sin(t), 0 * t], axis=1)
    g = sweep_tube(path, a, b, sides=32).geometry()
    assert g.is_watertight and g.volume > 0
    assert g.volume == pytest.approx(math.pi * a * b * math.pi * R, rel=0.02)


def test_hull_excess_known_answers():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert hull_excess_2d(square, step=0.01) == pytest.approx(0.0, abs=1e-12)
    # An L: the hull adds the triangle (1, .5)-(.5, 1)-(.5, .5); the hull edge's midpoint
    # (.75, .75) is the hull point farthest from the L, 0.25 above its edge y = 0.5.
    ell = np.array([[0, 0], [1, 0], [1, 0.5], [0.5, 0.5], [0.5, 1], [0, 1]], dtype=float)
    assert hull_excess_2d(ell, step=0.001) == pytest.approx(0.25, abs=1e-3)


def test_hull_excess_of_a_revolved_piece_sees_the_disc_across_the_axis():
    # Convex on its own, but revolved about r = 0 its section is it plus its mirror image,
    # a "V" whose hull spans the notch at (0, 0.2): (0, 1) is 0.8 / sqrt(1 + 0.8^2) from it.
    piece = np.array([[0, 0], [1, 0], [1, 1], [0, 0.2]], dtype=float)
    assert hull_excess_2d(piece, step=0.001) == pytest.approx(0.0, abs=1e-12)
    assert hull_excess_2d(piece, step=0.001, mirror=True) == pytest.approx(0.8 / math.sqrt(1.64), abs=1e-3)


def test_greedy_bands_split_a_bent_wall_but_not_a_straight_one():
    y = np.linspace(0, 0.1, 11)
    straight_o = np.stack([np.full(11, 0.05), y], 1)
    straight_i = straight_o - [0.004, 0]
    assert greedy_bands(straight_o, straight_i, 1e-3) == [(0, 10)]
    ang = np.linspace(0, np.pi / 2, 21)  # quarter circle shell, radius 5 cm, 4 mm thick
    outer = np.stack([0.05 * np.sin(ang), -0.05 * np.cos(ang)], 1)
    inner = outer * (0.046 / 0.05)
    bands = greedy_bands(outer, inner, 1e-3)
    assert len(bands) > 1 and bands[0][0] == 0 and bands[-1][1] == 20
    assert all(b0[1] == b1[0] for b0, b1 in zip(bands[:-1], bands[1:], strict=True))


# --------------------------------------------------------------------------- database


def test_summary_counts_and_order(db):
    assert db.summary() == {c: {"train": tr, "test": te} for c, (tr, te) in SMALL.items()}
    keys = [(m.category, m.model_id) for m in db.models()]
    assert keys == sorted(keys) and len(set(keys)) == len(keys)
    assert db.id == db.root.name  # what a scene's object_db names it by
    assert all(m.split == "test" for m in db.models("mug", "test"))
    m = db.models("can")[1]
    assert db.get("can", m.model_id) is m


def test_thesis_counts_and_stratified_splits():
    plan = plan_procedural(0, THESIS_COUNTS)
    for cat, (train, test) in THESIS_COUNTS.items():
        items = [p for p in plan if p["category"] == cat]
        assert sum(p["split"] == "train" for p in items) == train
        assert sum(p["split"] == "test" for p in items) == test
        for style in {p["style"] for p in items}:  # every style is in both splits
            assert {p["split"] for p in items if p["style"] == style} == {"train", "test"}
    assert len(plan) == 530
    assert plan == plan_procedural(0, THESIS_COUNTS)
    assert [p["split"] for p in plan] != [p["split"] for p in plan_procedural(1, THESIS_COUNTS)]
    assert scale_counts(THESIS_COUNTS, 0.1) == {"bottle": (3, 2), "bowl": (12, 4), "can": (8, 3), "mug": (13, 8)}


def test_unknown_category_and_model_are_named(db):
    with pytest.raises(ValueError, match="plate"):
        db.models("plate")
    with pytest.raises(ValueError, match="plate"):
        db.get("plate", "bowl-0000")
    with pytest.raises(ValueError, match="mug-9999"):
        db.get("mug", "mug-9999")
    with pytest.raises(ValueError, match="spoon"):
        ObjectDatabase.build_procedural("/nonexistent-never-built", counts={"spoon": (1, 1)}, progress=False)


def test_open_reports_missing_corrupt_and_incomplete_index(tmp_path, db):
    with pytest.raises(FileNotFoundError, match="index.json"):
        ObjectDatabase.open(tmp_path / "nothing")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "index.json").write_text("{not json")
    with pytest.raises(ValueError, match=str(bad / "index.json")):
        ObjectDatabase.open(bad)
    (bad / "index.json").write_text(json.dumps({"version": 1, "id": "x", "counts": {}}))
    with pytest.raises(ValueError, match="models"):
        ObjectDatabase.open(bad)
    index = json.loads((db.root / "index.json").read_text())
    index["models"].append({"category": "mug", "model_id": "mug-0100", "path": "mug/mug-0100"})
    (bad / "index.json").write_text(json.dumps(index))
    with pytest.raises(FileNotFoundError, match="meta.json"):
        ObjectDatabase.open(bad)


def test_model_geometry_is_canonical_watertight_and_real_sized(db):
    for m in db.models():
        mesh = m.visual_mesh()
        assert mesh.is_watertight and mesh.is_winding_consistent, m.model_id
        lo, hi = mesh.bounds
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=2e-6, err_msg=m.model_id)  # box-centred
        np.testing.assert_allclose(hi - lo, m.extents, atol=2e-6)
        assert m.diag == pytest.approx(np.linalg.norm(m.extents))
        (hmin, hmax), (wmin, wmax) = SIZE_RANGES[m.category]
        assert hmin <= m.extents[1] <= hmax, (m.model_id, m.extents)
        assert wmin <= max(m.extents[0], m.extents[2]) <= wmax, (m.model_id, m.extents)
        assert m.volume() == pytest.approx(mesh.volume)
        assert 0.02 < m.mass < 2.0, (m.model_id, m.mass)
        assert m.symmetric == (m.category != "mug")
        assert m.class_id == {"bottle": 1, "bowl": 2, "can": 4, "mug": 6}[m.category]
        if m.category != "mug":  # revolved about canonical y: x and z extents agree
            assert m.extents[0] == pytest.approx(m.extents[2], abs=1e-4)


def test_mug_handle_is_a_separate_part_along_plus_x(db):
    for m in db.models():
        handle = m.handle_mesh()
        if m.category != "mug":
            assert handle is None
            continue
        assert [p.role for p in m.visual_parts].count("handle") == 1
        assert handle.is_watertight
        direction = handle.centroid - m.visual_mesh().centroid
        direction[1] = 0.0
        assert float(direction @ MUG_HANDLE_AXIS) / np.linalg.norm(direction) > 0.99
        # The handle reaches the box's +x face: it is the part sticking out.
        assert handle.bounds[1, 0] == pytest.approx(m.extents[0] / 2, abs=1e-5)


def test_collision_parts_are_convex_few_and_cover_the_visual_surface(db):
    rng = np.random.default_rng(0)
    for m in db.models():
        hulls = m.collision_meshes()
        assert 1 <= len(hulls) <= 40, (m.model_id, len(hulls))
        for h in hulls:
            assert h.is_watertight and h.is_convex and h.volume > 0
        pts, _ = m.surface_points()
        pts = pts[rng.choice(len(pts), 800, replace=False)]
        inside = _in_any_hull_oracle(pts, hulls)
        if (~inside).any():  # outside every hull: distance to the union = to the nearest hull surface
            d = _Scene(trimesh.util.concatenate(hulls)).distance(pts[~inside])
            assert d.max() < 0.002, (m.model_id, d.max())
        # The library's half-space test (trimesh face planes) agrees with Qhull's.
        near = pts[:200] + rng.normal(scale=0.005, size=(200, 3))
        assert np.array_equal(inside_hulls(near, hulls), _in_any_hull_oracle(near, hulls))


def test_collision_union_volume_is_close_to_the_visual_volume(db):
    rng = np.random.default_rng(1)
    for m in db.models()[::2]:
        mesh, hulls = m.visual_mesh(), m.collision_meshes()
        pts = rng.uniform(-m.extents / 2, m.extents / 2, size=(20000, 3))
        in_hull = _in_any_hull_oracle(pts, hulls)
        in_vis = _Scene(mesh).contains(pts)
        box = float(np.prod(m.extents))
        # Volume the hulls add / lose, spread over the visual surface: a mean thickness. The
        # hulls add the chords across a cavity's wedges and a filled punt or lid recess ...
        added = (in_hull & ~in_vis).mean() * box / mesh.area
        assert added < 0.002, (m.model_id, added)
        # ... and lose almost nothing.
        lost = (in_vis & ~in_hull).mean() * box / mesh.area
        assert lost < 0.0002, (m.model_id, lost)


def _probes(m) -> dict:
    return json.loads((m.path / "meta.json").read_text())["probes"]


def test_bowls_and_mugs_stay_hollow_for_physics(db):
    for m in db.models("bowl") + db.models("mug"):
        mesh, hulls = m.visual_mesh(), m.collision_meshes()
        scene = _Scene(mesh)
        probes = _probes(m)
        cavity = np.array(probes["cavity"])
        assert not scene.contains(cavity).any()
        assert not _in_any_hull_oracle(cavity, hulls).any(), m.model_id
        for c in cavity:  # an open cup: walls below and around, nothing above
            assert scene.hits(c, [0, -1, 0]) and not scene.hits(c, [0, 1, 0])
            for d in ([1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1]):
                assert scene.hits(c, d)
        wall = np.array(probes["wall"])
        assert scene.contains(wall).all() and _in_any_hull_oracle(wall, hulls).all()
    for m in db.models("bowl"):  # independent of the probes: the box centre is in the cavity
        assert not _Scene(m.visual_mesh()).contains([[0.0, 0.0, 0.0]])[0]
        assert not _in_any_hull_oracle(np.zeros((1, 3)), m.collision_meshes())[0]


def test_mug_handle_has_a_hole_through_it(db):
    for m in db.models("mug"):
        mesh, hulls = m.visual_mesh(), m.collision_meshes()
        scene = _Scene(mesh)
        hole = np.array(_probes(m)["handle_hole"])
        assert not scene.contains(hole).any() and not _in_any_hull_oracle(hole, hulls).any(), m.model_id
        h = hole[0]
        assert not scene.hits(h, [0, 0, 1]) and not scene.hits(h, [0, 0, -1])  # see-through along z
        for d in ([1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]):  # closed loop in the x-y plane
            assert scene.hits(h, d), (m.model_id, d)
        # the same loop for the physics: a segment through the hole along z misses all hulls
        seg = h + np.linspace(-0.02, 0.02, 41)[:, None] * np.array([0, 0, 1.0])
        assert not _in_any_hull_oracle(seg, hulls).any()


def test_parts_materials_and_textures(db):
    roles = {"bottle": {"body", "cap"}, "bowl": {"body", "interior"}, "can": {"body", "lid", "bottom"},
             "mug": {"body", "interior", "handle"}}
    colours = set()
    for m in db.models():
        assert roles[m.category] <= {p.role for p in m.visual_parts}
        for p in m.visual_parts:
            text = p.file.read_text()
            assert "\nvn " in text
            colours.add(p.material.base_color)
            if p.material.texture is not None:
                assert "\nvt " in text
                img = cv2.imread(str(p.material.texture))
                assert img is not None and img.ndim == 3 and img.std() > 5
    assert any(p.material.texture for m in db.models("can") for p in m.visual_parts)
    assert len(colours) > 10


def test_surface_points_are_on_the_surface_deterministic_and_cached(db):
    m = db.models("mug")[0]
    pts, nrm = m.surface_points()
    assert pts.shape == nrm.shape == (4096, 3)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-5)
    mesh = m.visual_mesh()
    _, dist, _ = trimesh.proximity.closest_point(mesh, pts[:500])
    assert dist.max() < 1e-5
    outside = ~_Scene(mesh).contains(pts[:500] + 5e-4 * nrm[:500])
    assert outside.mean() > 0.97  # normals point out of the solid
    pts2, _ = m.surface_points()
    np.testing.assert_array_equal(pts, pts2)
    small, _ = m.surface_points(256)
    assert (m.path / "surface_256.npy").is_file() and small.shape == (256, 3)
    np.testing.assert_array_equal(small, m.surface_points(256)[0])


def test_same_seed_gives_identical_files_and_other_seed_differs(tmp_path):
    counts = {"bottle": (1, 0), "bowl": (0, 1), "can": (1, 0), "mug": (1, 0)}
    a = ObjectDatabase.build_procedural(tmp_path / "a", seed=5, counts=counts, progress=False)
    b = ObjectDatabase.build_procedural(tmp_path / "b", seed=5, counts=counts, progress=False, workers=2)
    c = ObjectDatabase.build_procedural(tmp_path / "c", seed=6, counts=counts, progress=False)
    da, db_, dc = _tree_digest(a.root), _tree_digest(b.root), _tree_digest(c.root)
    # every model file is identical; the indexes differ only in the id, the folder's name
    assert da.pop("index.json") != db_.pop("index.json")
    assert da == db_
    assert {**a.index, "id": "b"} == b.index and a.id == "a"
    assert da["mug/mug-0000/visual.obj"] != dc["mug/mug-0000/visual.obj"]


def test_build_resumes_and_ensure_reuses(tmp_path):
    counts = {"bottle": (1, 1), "mug": (2, 0)}
    root = tmp_path / "db"
    db = ObjectDatabase.build_procedural(root, seed=2, counts=counts, progress=False)
    reference = _tree_digest(root)
    kept = root / "bottle" / "bottle-0000" / "visual.obj"
    stamp = kept.stat().st_mtime_ns
    # Simulate a killed run: one model missing, a half-written temp folder, no index.
    import shutil

    shutil.rmtree(root / "mug" / "mug-0001")
    (root / "mug" / ".tmp-mug-0001-999").mkdir()
    (root / "index.json").unlink()
    with pytest.raises(FileNotFoundError):
        ObjectDatabase.open(root)
    db = ObjectDatabase.ensure(root, seed=2, counts=counts, progress=False)
    assert _tree_digest(root) == reference
    assert kept.stat().st_mtime_ns == stamp  # finished models were not rebuilt
    assert not list(root.glob("*/.tmp-*"))
    index_stamp = (root / "index.json").stat().st_mtime_ns
    db = ObjectDatabase.ensure(root, seed=2, counts=counts, progress=False)
    assert (root / "index.json").stat().st_mtime_ns == index_stamp and len(db) == 4
    db = ObjectDatabase.ensure(root, seed=2, counts={"bottle": (1, 0)}, progress=False)
    assert db.summary() == {"bottle": {"train": 1, "test": 0}} and not (root / "mug" / "mug-0000").exists()


def test_cli_summary(tmp_path, capsys):
    from data.__main__ import main

    out = tmp_path / "cli"
    assert main(["objects", "--out", str(out), "--counts-scale", "0.01", "--summary", "--no-progress",
                 "--workers", "1"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary == {c: {"train": 1, "test": 1} for c in TABLETOP_CATEGORIES}
    assert ObjectDatabase.open(out).summary() == summary
    assert os.path.isfile(out / "index.json")


def _ensure_in_child(args) -> dict:
    root, counts = args
    return ObjectDatabase.ensure(root, seed=4, counts=counts, progress=False).summary()


def test_concurrent_ensure_builds_once_and_agrees(tmp_path):
    import multiprocessing as mp

    counts = {"can": (2, 1), "bowl": (1, 0)}
    root = str(tmp_path / "shared")
    with mp.get_context("spawn").Pool(2) as pool:
        summaries = pool.map(_ensure_in_child, [(root, counts), (root, counts)])
    assert summaries[0] == summaries[1] == {"bowl": {"train": 1, "test": 0}, "can": {"train": 2, "test": 1}}
    reference = ObjectDatabase.build_procedural(tmp_path / "alone", seed=4, counts=counts, progress=False)
    # the same files, bar the index's id (each folder's own name)
    shared = {k: v for k, v in _tree_digest(Path(root)).items() if k not in (".build.lock", "index.json")}
    alone = {k: v for k, v in _tree_digest(reference.root).items() if k not in (".build.lock", "index.json")}
    assert shared == alone
    assert {**ObjectDatabase.open(root).index, "id": "alone"} == reference.index
    meta = Path(root) / "can" / "can-0000" / "meta.json"
    assert meta.stat().st_mode & 0o044 == 0o044  # readable by group and others: a shared database


def test_material_rejects_out_of_range_values():
    from data.objects.model import Material

    with pytest.raises(ValueError, match="roughness"):
        Material((0.5, 0.5, 0.5, 1.0), 1.5, 0.0)
    with pytest.raises(ValueError, match="base_color"):
        Material((0.5, 0.5, 1.0), 0.5, 0.0)


@pytest.mark.parametrize("category", ["bowl", "mug", "bottle", "can"])
def test_generator_sweep_hollow_and_bounded(category):
    """Many drafts per generator (no files): hull budget, cavity/hole probes empty, walls solid."""
    from data.conventions import category_id
    from data.objects.database import _generator

    gen = _generator(category)
    for i in range(36):
        draft = gen.generate(np.random.default_rng([11, category_id(category), i]), i)
        assert 1 <= len(draft.hulls) <= 40, (category, i, len(draft.hulls))
        eqs = [ConvexHull(np.asarray(h)).equations for h in draft.hulls]

        def inside(p, eqs=eqs):
            p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
            return np.any([np.all(p @ e[:, :3].T + e[:, 3] <= 1e-9, axis=1) for e in eqs], axis=0)

        for key in ("cavity", "handle_hole"):
            if key in draft.probes:
                assert not inside(draft.probes[key]).any(), (category, i, draft.params["style"], key)
        assert inside(draft.probes["wall"]).all(), (category, i, draft.params["style"])
