"""Exact convex penetration tests against closed-form answers and an independent 2D SAT."""

import math

import numpy as np
import pytest

from data.conventions import rot_z, upright_pose
from data.scene_spec import PlacedObject
from recon.collision import (
    PosedHulls,
    canonical_hulls,
    penetration_depth,
    plane_directions,
    pose_hulls,
    separating_translation,
)


def box(lo, hi) -> np.ndarray:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def prism(polygon_xy: np.ndarray, z0: float, z1: float) -> np.ndarray:
    return np.concatenate([np.c_[polygon_xy, np.full(len(polygon_xy), z0)], np.c_[polygon_xy, np.full(len(polygon_xy), z1)]])


def sat_mtv_2d(a: np.ndarray, b: np.ndarray) -> float:
    """Reference: minimum translation distance separating two convex polygons (SAT)."""
    best = math.inf
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([edges[:, 1], -edges[:, 0]], 1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        for n in normals:
            pa, pb = a @ n, b @ n
            overlap = min(pa.max() - pb.min(), pb.max() - pa.min())
            if overlap <= 0:
                return 0.0
            best = min(best, overlap)
    return best


def test_boxes_depth_and_in_plane_separation_are_exact():
    a = PosedHulls.from_parts([box([0, 0, 0], [0.1, 0.1, 0.1])])
    b = PosedHulls.from_parts([box([0.08, 0.03, 0.02], [0.2, 0.2, 0.3])])
    # Overlaps: x 0.02, y 0.07, z 0.08 -> the smallest translation is 0.02 along +x.
    assert penetration_depth(a, b) == pytest.approx(0.02, abs=1e-12)
    sep = separating_translation(a, b, clearance=0.0, directions=72)
    assert sep.distance == pytest.approx(0.02, abs=1e-9)
    np.testing.assert_allclose(sep.vector, [0.02, 0.0, 0.0], atol=1e-9)
    # With a clearance the boxes end that far apart.
    sep = separating_translation(a, b, clearance=0.003, directions=72)
    assert sep.distance == pytest.approx(0.023, abs=1e-9)
    moved = b.translated(sep.vector)
    assert penetration_depth(a, moved) == 0.0
    assert penetration_depth(a, moved, clearance=0.0031) > 0  # exactly 3 mm apart


def test_apart_and_stacked_objects():
    a = PosedHulls.from_parts([box([0, 0, 0], [0.1, 0.1, 0.1])])
    apart = PosedHulls.from_parts([box([0.12, 0, 0], [0.2, 0.1, 0.1])])
    assert penetration_depth(a, apart) == 0.0
    assert separating_translation(a, apart).distance == 0.0
    assert penetration_depth(a, apart, clearance=0.021) > 0  # 2 cm gap < clearance
    # Above the other one: in-plane moves never meet it, whatever the footprints do.
    above = PosedHulls.from_parts([box([0.0, 0.0, 0.15], [0.1, 0.1, 0.2])])
    assert separating_translation(a, above).distance == 0.0


@pytest.mark.parametrize("seed", range(5))
def test_rotated_prisms_match_2d_sat(seed):
    rng = np.random.default_rng(seed)
    sq = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    pa = (sq * rng.uniform(0.02, 0.06, 2)) @ rot_z(rng.uniform(0, np.pi))[:2, :2].T
    pb = (sq * rng.uniform(0.02, 0.06, 2)) @ rot_z(rng.uniform(0, np.pi))[:2, :2].T + rng.uniform(-0.03, 0.03, 2)
    a = PosedHulls.from_parts([prism(pa, 0.0, 0.1)])
    b = PosedHulls.from_parts([prism(pb, 0.02, 0.05)])
    want = sat_mtv_2d(pa, pb)
    sep = separating_translation(a, b, directions=720)
    # The fan of directions is 0.5 degree apart: the found move is at most 1/cos(0.25 deg) long.
    assert want <= sep.distance + 1e-9 <= want / math.cos(math.radians(0.25)) + 1e-6
    assert penetration_depth(a, b.translated(sep.vector)) == pytest.approx(0.0, abs=1e-9)
    # The 3D depth can only be smaller than the in-plane one (vertical moves also count).
    assert penetration_depth(a, b) <= want + 1e-9


def test_union_of_parts_needs_the_first_free_gap():
    # Two parts with a 1 cm slot between them (x from 0.05 to 0.06).
    a = PosedHulls.from_parts([box([0, 0, 0], [0.05, 0.1, 0.1]), box([0.06, 0, 0], [0.11, 0.1, 0.1])])
    # 3 cm wide: it does not fit the slot, so along x it must clear both parts (7 cm);
    # along y it leaves after 6 cm.
    wide = PosedHulls.from_parts([box([0.04, 0.04, 0], [0.07, 0.06, 0.1])])
    sep = separating_translation(a, wide, directions=4)
    assert sep.distance == pytest.approx(0.06, abs=1e-9)
    assert abs(sep.vector[0]) < 1e-12
    assert penetration_depth(a, wide.translated(sep.vector)) == 0.0
    # 8 mm wide, 3 mm into the left part: 3 mm to the right it sits in the slot.
    narrow = PosedHulls.from_parts([box([0.047, 0.04, 0], [0.055, 0.06, 0.1])])
    sep = separating_translation(a, narrow, directions=4)
    np.testing.assert_allclose(sep.vector, [0.003, 0.0, 0.0], atol=1e-9)
    assert penetration_depth(a, narrow.translated(sep.vector)) == 0.0


def test_cached_facets_follow_translations_exactly(small_db):
    from recon.collision import FacetCache, minkowski_facets

    mug, bowl = small_db.models("mug")[0], small_db.models("bowl")[0]
    a = pose_hulls(mug, PlacedObject.from_pose("mug", mug.model_id, upright_pose(0.0, 0.0, 0.05, 0.3)))
    b = pose_hulls(bowl, PlacedObject.from_pose("bowl", bowl.model_id, upright_pose(0.03, 0.01, 0.05, 1.1)))
    cache = FacetCache()
    first = separating_translation(a, b, clearance=0.004, cache=cache)
    assert len(cache) > 0
    for da, db_ in [([0.01, -0.02, 0.0], [0.0, 0.0, 0.0]), ([0.0, 0.0, 0.0], [-0.015, 0.005, 0.0]),
                    ([0.002, 0.0, 0.0], [0.0, 0.03, 0.0])]:
        ta, tb = a.translated(da), b.translated(db_)
        assert ta.posing == a.posing and tb.posing == b.posing
        fresh = separating_translation(ta, tb, clearance=0.004)
        cached = separating_translation(ta, tb, clearance=0.004, cache=cache)
        np.testing.assert_allclose(cached.vector, fresh.vector, atol=1e-12)
        assert penetration_depth(ta, tb, 0.004, cache) == pytest.approx(penetration_depth(ta, tb, 0.004), abs=1e-12)
        # The same planes (Qhull may list them in another order).
        got, want = cache.facets(ta, tb, 0, 0), minkowski_facets(ta.parts[0], tb.parts[0])
        assert len(got) == len(want)
        gap = np.abs(got[:, None, :] - want[None, :, :]).max(axis=2)
        assert gap.min(axis=1).max() < 1e-9
    assert first.distance > 0
    # A new posing (another scale or rotation) never reads the old facets.
    assert pose_hulls(mug, PlacedObject.from_pose("mug", mug.model_id, upright_pose(0.0, 0.0, 0.05, 0.3))).posing != a.posing


def test_a_separation_farther_than_the_caller_may_move_is_refused():
    a = PosedHulls.from_parts([box([0, 0, 0], [0.1, 0.1, 0.1])])
    inside = PosedHulls.from_parts([box([0.04, 0.04, 0], [0.06, 0.06, 0.1])])  # needs 6 cm
    with pytest.raises(ValueError, match="no in-plane separation"):
        separating_translation(a, inside, directions=8, max_distance=0.05)
    assert separating_translation(a, inside, directions=8, max_distance=0.1).distance == pytest.approx(0.06)


def test_model_hulls_follow_the_placement(small_db):
    m = small_db.models("can")[0]
    obj = PlacedObject.from_pose("can", m.model_id, upright_pose(0.1, -0.2, 0.3, 0.7), scale=1.5)
    h = pose_hulls(m, obj)
    assert len(h.parts) == len(canonical_hulls(m))
    lo, hi = h.box
    # Upright: the height (canonical y) is along world z, scaled.
    assert hi[2] - lo[2] == pytest.approx(1.5 * m.extents[1], rel=2e-3)
    np.testing.assert_allclose((lo + hi) / 2, [0.1, -0.2, 0.3], atol=2e-3)


def test_plane_directions_are_unit_and_in_plane():
    d = plane_directions(8)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.all(d[:, 2] == 0)
    with pytest.raises(ValueError):
        plane_directions(2)


@pytest.mark.parametrize("seed", range(8))
def test_separation_lower_bound_is_the_hull_distance(seed):
    from scipy.optimize import nnls

    from recon.collision import separation_lower_bound

    rng = np.random.default_rng(seed)
    a = rng.normal(0, 0.03, (30, 3))
    b = rng.normal(0, 0.03, (25, 3)) + rng.uniform(-0.1, 0.1, 3)

    # Reference distance between the hulls: min |A' lam - B' mu| over the two simplices, as
    # non-negative least squares with the sum-to-one rows weighted heavily.
    w = 1e4
    M = np.zeros((5, 55))
    M[:3, :30], M[:3, 30:] = a.T, -b.T
    M[3, :30], M[4, 30:] = w, w
    lam, _ = nnls(M, np.array([0, 0, 0, w, w]), maxiter=5000)
    ref = float(np.linalg.norm(lam[:30] @ a - lam[30:] @ b))
    lb = separation_lower_bound(a, b, stop_above=np.inf, max_iter=100)
    assert ref - 1e-4 <= lb <= ref + 1e-6  # a valid bound, and converged GJK is the distance
    # Stopping early still gives a valid (smaller) bound above the threshold asked for.
    if ref > 0.01:
        early = separation_lower_bound(a, b, stop_above=0.005)
        assert 0.005 < early <= ref + 1e-6
