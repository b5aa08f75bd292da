"""Covering the observation (recon.cover): the geometry on its own, then on the top-down
view of ``small_scene`` rendered at the benchmark's 640x480 with SimKinect depth."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from data.conventions import quat_wxyz_from_matrix, rot_z, upright_pose
from recon.cover import (
    CoverConfig,
    DepthObservation,
    _cover_axis,
    cover_observations,
    polygon_distance,
    register_footprint,
)
from recon.reconstruct import ReconConfig, reconstruct_scene
from recon.support import background_points, fit_table_plane, frame_depth

# ----------------------------------------------------------------------------- geometry


def test_polygon_distance_is_zero_inside_and_the_edge_distance_outside():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])  # counter-clockwise
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1.0, 2.0, size=(500, 2))
    got = polygon_distance(xy, square)
    t = np.linspace(0, 1, 2001)
    edge_points = np.concatenate([square[k] + t[:, None] * (square[(k + 1) % 4] - square[k]) for k in range(4)])
    brute = np.linalg.norm(xy[:, None] - edge_points[None], axis=2).min(axis=1)
    inside = np.all((xy >= 0) & (xy <= 1), axis=1)
    assert np.all(got[inside] == 0)
    np.testing.assert_allclose(got[~inside], brute[~inside], atol=1e-3)


@pytest.mark.parametrize(("lo", "hi", "extent", "growth", "shift"), [
    (-0.02, 0.02, 0.06, 1.0, 0.0),     # inside: unchanged
    (-0.01, 0.05, 0.06, 1.0, 0.02),    # as long as the box, off-centre: shifted just enough
    (0.00, 0.04, 0.06, 1.0, 0.01),     # shorter, sticking out on one side: shifted by the overhang
    (-0.05, 0.07, 0.06, 2.0, 0.01),    # longer: grown to it and centred on it
    (-0.20, 0.20, 0.06, 3.0, 0.0),     # far longer: growth capped
])
def test_cover_axis_grows_or_shifts_but_never_shrinks(lo, hi, extent, growth, shift):
    f, s = _cover_axis(lo, hi, extent, max_growth=3.0)
    assert f == pytest.approx(growth) and s == pytest.approx(shift, abs=1e-12)
    if f < 3.0:  # what it could cover, it covers
        assert s - f * extent / 2 <= lo + 1e-12 and hi <= s + f * extent / 2 + 1e-12


def footprint_cells(points_world_xy: np.ndarray, cell: float) -> np.ndarray:
    """xy centres of the occupied cells of a grid, as :func:`recon.cover.observed_voxels` gives."""
    keys = np.unique(np.floor(points_world_xy / cell).astype(int), axis=0)
    return (keys + 0.5) * cell


def test_a_turned_and_shifted_mug_is_laid_back_over_its_footprint(small_db):
    """The observed cells are a mug's footprint at 90 degrees and (12, -8) mm from the twin;
    the bare table is seen around it. The search finds that turn and shift."""
    cfg = CoverConfig()
    mug = small_db.models("mug")[0]
    samples = mug.surface_points()[0]
    R_twin = upright_pose(0, 0, 0, 0.0)[:3, :3]
    R_true = rot_z(math.pi / 2) @ R_twin
    true_shift = np.array([0.012, -0.008])
    observed = footprint_cells((samples @ R_true.T)[:, :2] + true_shift, cfg.voxel_m)
    grid = footprint_cells(np.random.default_rng(1).uniform(-0.15, 0.15, size=(40000, 2)), cfg.voxel_m)
    table = grid[np.min(np.linalg.norm(grid[:, None] - observed[None], axis=2), axis=1) > cfg.voxel_m]
    yaw, shift = register_footprint(R_twin, samples, observed, table, cfg)
    assert abs(math.degrees(yaw) - 90.0) <= cfg.mug_yaw_step_deg / 2 + 1e-6
    assert np.linalg.norm(shift - true_shift) <= 1.5 * cfg.voxel_m


def can_seen_from_above(small_db, seed: int):
    """A can model on the plane z = 0: ``(model, lid, placed)``, its lid as 400 points seen
    from above (world, metres) and ``placed(extents_scale)``, the can standing at the origin
    with that box scale."""
    from data.scene_spec import PlacedObject

    can = small_db.models("can")[0]
    w, h = can.extents[0], can.extents[1]
    rng = np.random.default_rng(seed)
    r, t = w / 2 * np.sqrt(rng.uniform(0, 1, 400)), rng.uniform(0, 2 * np.pi, 400)
    lid = np.stack([r * np.cos(t), r * np.sin(t), np.full(400, h)], axis=1)

    def placed(extents_scale):
        T = upright_pose(0.0, 0.0, h * extents_scale[1] / 2, 0.0)
        return PlacedObject.from_pose("can", can.model_id, T, extents_scale=extents_scale)

    return can, lid, placed


def test_height_follows_the_top_but_a_tower_is_held_to_the_anisotropy_bound(small_db):
    """From above, the points' top is the object's top: a can's twin grows to it. A stray
    box given a tall neighbour's points would grow into a tower that falls in the twin: its
    height scale stays within ``max_anisotropy`` times its width scale, on its own model or
    on the best-proportioned one of its class."""
    from recon.cover import cover_object
    from recon.support import TablePlane

    cfg = CoverConfig()
    plane = TablePlane(np.array([0.0, 0.0, 1.0]), 0.0)
    can, lid, placed = can_seen_from_above(small_db, seed=0)
    short, rec = cover_object(placed((1.0, 0.8, 1.0)), can.extents, lid, plane, cfg)
    assert short.extents_scale[1] == pytest.approx(1.0, abs=0.02), rec  # grown to the top
    tower_points = lid * np.array([1.0, 1.0, 3.0])  # a top three times the can's height
    tower, rec = cover_object(placed((1.0, 1.0, 1.0)), can.extents, tower_points, plane, cfg)
    assert tower.extents_scale[1] == pytest.approx(cfg.max_anisotropy * max(tower.extents_scale[0], tower.extents_scale[2]))
    assert rec["growth"][1] == pytest.approx(cfg.max_anisotropy * max(rec["growth"][0], rec["growth"][2]), abs=1e-3)
    assert rec["growth"][1] < 2.5  # not the 3x its points asked for
    # With the class's models to move to, a top beyond every can's proportions (6 times this
    # one's height) is still held to the bound, on the can of the nearest proportions.
    from recon.cover import aspect

    cans = small_db.models("can")
    spire, rec = cover_object(placed((1.0, 1.0, 1.0)), can.extents, lid * np.array([1.0, 1.0, 6.0]), plane, cfg,
                              alternatives=cans)
    assert spire.model_id == max(cans, key=lambda m: aspect(m.extents)).model_id
    assert spire.extents_scale[1] == pytest.approx(cfg.max_anisotropy * max(spire.extents_scale[0], spire.extents_scale[2]))


def test_a_box_too_tall_for_its_model_moves_to_a_model_of_fitting_proportions(small_db):
    """Matching stretches any can model to the network's box, a squat one too; when the lid
    asks for a box taller than ``max_anisotropy`` allows on that model, the twin moves to the
    class's model whose height over width fits (here exactly the real one) and reaches the
    lid, instead of being held below it. Without alternatives it keeps its model, held."""
    from data.scene_spec import PlacedObject
    from recon.cover import aspect, cover_object, proportioned_model
    from recon.support import TablePlane

    cfg = CoverConfig(max_anisotropy=1.5)  # the small database's cans differ less than the full one's
    plane = TablePlane(np.array([0.0, 0.0, 1.0]), 0.0)
    cans = small_db.models("can")
    tall = max(cans, key=lambda m: aspect(m.extents))
    squat = min(cans, key=lambda m: aspect(m.extents))
    assert aspect(tall.extents) > cfg.max_anisotropy * aspect(squat.extents)
    w, h = tall.extents[0], tall.extents[1]
    rng = np.random.default_rng(3)
    r, t = w / 2 * np.sqrt(rng.uniform(0, 1, 400)), rng.uniform(0, 2 * np.pi, 400)
    lid = np.stack([r * np.cos(t), r * np.sin(t), np.full(400, h)], axis=1)  # the tall can's lid
    # the network's box: the real width, two thirds of the height, on the squat model
    box = np.array([w, 2 * h / 3, w])
    ratio = box / squat.extents
    twin = PlacedObject.from_pose("can", squat.model_id, upright_pose(0.0, 0.0, box[1] / 2, 0.0),
                                  scale=float(np.prod(ratio) ** (1 / 3)),
                                  extents_scale=tuple(ratio / np.prod(ratio) ** (1 / 3)))
    assert proportioned_model(np.array([w, h, w]), cans).model_id == tall.model_id

    moved, rec = cover_object(twin, squat.extents, lid, plane, cfg, alternatives=cans)
    assert moved.model_id == tall.model_id and rec["model_swap"] == {"from": squat.model_id, "to": tall.model_id}
    height = tall.extents[1] * np.asarray(moved.mesh_scale)[1]
    assert height == pytest.approx(h, abs=0.003), rec  # up to the lid
    assert tall.extents[0] * np.asarray(moved.mesh_scale)[0] == pytest.approx(w, abs=0.006)

    held, rec = cover_object(twin, squat.extents, lid, plane, cfg)  # no alternatives: held to the bound
    assert held.model_id == squat.model_id and "model_swap" not in rec
    es = np.asarray(held.extents_scale)
    assert es[1] == pytest.approx(cfg.max_anisotropy * max(es[0], es[2]))
    assert squat.extents[1] * np.asarray(held.mesh_scale)[1] < h - 0.01


def test_a_twin_too_tall_is_lowered_and_a_neighbours_points_do_not_raise_it(small_db):
    """A can's twin 10 mm taller than its observed lid comes down to it (the slack is 4 mm:
    a grasp planned at a twin's too-high rim closes above the real one). Points of a taller
    neighbour handed to the can at the edge of its blob, beyond its own footprint, do not
    raise it to the neighbour's height."""
    from recon.cover import cover_object
    from recon.support import TablePlane

    cfg = CoverConfig()
    plane = TablePlane(np.array([0.0, 0.0, 1.0]), 0.0)
    can, lid, placed_scaled = can_seen_from_above(small_db, seed=1)
    w, h = can.extents[0], can.extents[1]
    rng = np.random.default_rng(2)

    def placed(height_scale):
        return placed_scaled((1.0, height_scale, 1.0))

    tall = 1.0 + 0.010 / h  # 10 mm too tall
    lowered, rec = cover_object(placed(tall), can.extents, lid, plane, cfg)
    assert lowered.extents_scale[1] == pytest.approx(1.0, abs=0.01), rec
    near = 1.0 + 0.003 / h  # within the slack: left alone
    kept, _ = cover_object(placed(near), can.extents, lid, plane, cfg)
    assert kept.extents_scale[1] == pytest.approx(near)
    # 30 points of a neighbour 40 mm taller, 15-25 mm beyond the can's side
    a = rng.uniform(0, 2 * np.pi, 30)
    rho = w / 2 + rng.uniform(0.015, 0.025, 30)
    neighbour = np.stack([rho * np.cos(a), rho * np.sin(a), np.full(30, h + 0.04)], axis=1)
    covered, rec = cover_object(placed(1.0), can.extents, np.concatenate([lid, neighbour]), plane, cfg)
    assert covered.extents_scale[1] == pytest.approx(1.0, abs=0.01), rec
    # Nor does the side of a taller neighbour leaning over the can's edge: a sliver of the
    # footprint (20 degrees of its rim), not a top that spans it.
    a = rng.uniform(0.0, np.radians(20), 30)
    rho = w / 2 - rng.uniform(0.0, 0.006, 30)
    leaning = np.stack([rho * np.cos(a), rho * np.sin(a), h + rng.uniform(0.01, 0.06, 30)], axis=1)
    covered, rec = cover_object(placed(1.0), can.extents, np.concatenate([lid, leaning]), plane, cfg)
    assert covered.extents_scale[1] == pytest.approx(1.0, abs=0.01), rec
    # A box too short still grows to a lid that spans it.
    short, rec = cover_object(placed(0.8), can.extents, np.concatenate([lid, leaning]), plane, cfg)
    assert short.extents_scale[1] == pytest.approx(1.0, abs=0.02), rec


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="percentile"):
        CoverConfig(percentile=60.0)
    with pytest.raises(ValueError, match="max_growth"):
        CoverConfig(max_growth=0.5)
    with pytest.raises(ValueError, match="voxel_m"):
        CoverConfig(voxel_m=0.0)


# ----------------------------------------------------------------------------- rendered scene


@pytest.fixture(scope="module")
def observed(small_scene, small_db):
    """(scene, [top-down view], table plane): the view at the benchmark's resolution, where a
    pixel is about 1.2 mm on the table (the recon fixture's 320x240 doubles that)."""
    from data.render import RenderConfig, SceneRenderer
    from data.simkinect import add_kinect_noise
    from data.viewpoints import camera_poses

    renderer = SceneRenderer(small_scene, small_db, RenderConfig(width=640, height=480))
    frame = renderer.render_frame(camera_poses()[0], "0000", info={"view": 0})
    del renderer
    frame.depth_noisy = add_kinect_noise(frame.depth, np.random.default_rng(7),
                                         focal_baseline=float(frame.intrinsics[0, 0]) * 0.075)
    plane = fit_table_plane(background_points(frame, "noisy", frame.mask > 0))
    views = [DepthObservation(frame_depth(frame, "noisy"), frame.intrinsics, frame.camera_pose)]
    return small_scene, views, plane


def horizontal_extent(obj, db) -> float:
    """Largest world-xy extent (m) of an object's box."""
    m = db.get(obj.category, obj.model_id)
    return float((np.abs(np.asarray(obj.pose)[:3, :3]) @ (m.extents * np.asarray(obj.mesh_scale)))[:2].max())


def handle_yaw_error_deg(a, b) -> float:
    ua, ub = np.asarray(a.pose)[:2, 0], np.asarray(b.pose)[:2, 0]
    return abs(math.degrees(math.atan2(ua[0] * ub[1] - ua[1] * ub[0], float(ua @ ub))))


@pytest.mark.render
@pytest.mark.parametrize("cover_noise", ["exact", "shrunk"])
def test_boxes_cover_their_observed_points(observed, small_db, cover_noise):
    """Exact boxes stay (nearly) as they are; boxes shrunk to 75 % across (the shipped network's
    twin objects were a median 0.74 of the true width), moved 15 mm and
    (mugs) turned 90 degrees are grown, moved and turned back."""
    gt, views, plane = observed
    rng = np.random.default_rng(3)
    twins = list(gt.objects)
    if cover_noise == "shrunk":
        twins = []
        for o in gt.objects:
            d = rng.normal(size=2)
            x, y = np.asarray(o.position[:2]) + 0.015 * d / np.linalg.norm(d)
            R = np.asarray(o.pose)[:3, :3]
            if o.category == "mug":
                R = rot_z(math.pi / 2) @ R
            twins.append(dataclasses.replace(o, position=(x, y, o.position[2]), quaternion=tuple(quat_wxyz_from_matrix(R)),
                                             extents_scale=(0.75, 1.0, 0.75)))
    covered, records = cover_observations(twins, views, plane, small_db, CoverConfig(), 0.0005)
    assert len(covered) == len(gt.objects) and all("voxels" in r for r in records), records
    widths, errors = [], []
    for g, t, c, r in zip(gt.objects, twins, covered, records, strict=True):
        width = horizontal_extent(c, small_db) / horizontal_extent(g, small_db)
        err = 1000 * float(np.linalg.norm(np.asarray(c.position[:2]) - np.asarray(g.position[:2])))
        where = (cover_noise, g.category, g.instance_id, r)
        if cover_noise == "exact":
            assert width <= 1.06 and err <= 6.0, (where, width, err)
        else:
            # Touching neighbours: a twin moved towards one may be given a few of its points
            # (grown too much) or lose some of its own to it (moved the wrong way): measured
            # here, 5 of 7 objects end within 10 mm; none grows past 1.3 and none shrinks.
            assert width <= 1.3, (where, width, err)
            assert horizontal_extent(c, small_db) > horizontal_extent(t, small_db)
        assert c.position[2] > plane.height_at(*c.position[:2])  # back on the table
        widths.append(width)
        errors.append(err)
    if cover_noise == "shrunk":  # from 0.75 and 15 mm
        assert 0.9 <= np.median(widths) <= 1.1 and np.median(errors) <= 8.0, (widths, errors)
        assert np.mean(np.asarray(errors) <= 10.0) >= 0.7, errors
    mugs = [(g, c) for g, c in zip(gt.objects, covered, strict=True) if g.category == "mug"]
    assert mugs and sum(handle_yaw_error_deg(g, c) <= 20.0 for g, c in mugs) >= len(mugs) - 1, \
        [handle_yaw_error_deg(g, c) for g, c in mugs]


@pytest.mark.render
def test_the_pipeline_covers_by_default_and_not_when_told(recon_scene_dir, small_db):
    on = reconstruct_scene(recon_scene_dir, small_db, ReconConfig(refine=False, model_set="closed"))
    assert "cover" in on.timings and all("cover" in rec for rec in on.spec.provenance["objects"])
    off = reconstruct_scene(recon_scene_dir, small_db, ReconConfig(refine=False, model_set="closed",
                                                                   cover=CoverConfig(enabled=False)))
    assert "cover" not in off.timings and not any("cover" in rec for rec in off.spec.provenance["objects"])
