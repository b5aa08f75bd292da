"""3D IoU: known answers, an independent half-space reference, NOCS's literal code, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection
from scipy.spatial.transform import Rotation

from data.conventions import make_sRT, rot_x, rot_y, rot_z
from posenet.metrics import iou_3d, iou_3d_batch

CUBE = np.ones(3)
FAR = np.array([0.1, -0.05, 0.8])  # a typical camera-frame position (NOCS mode dislikes the origin)


def box(R=np.eye(3), t=(0.0, 0.0, 0.0), s=1.0) -> np.ndarray:
    return make_sRT(R, np.asarray(t, dtype=float), s)


# --------------------------------------------------------------------------- oracles


def nocs_literal_iou(RT_1, RT_2, scales_1, scales_2, handle_visibility, class_name_1, class_name_2):
    """Transcription of NOCS's compute_3d_iou_new, step by step, scalar code (the oracle)."""

    def bbox_3xN(scale):
        sx, sy, sz = scale[0] / 2, scale[1] / 2, scale[2] / 2
        pts = np.array(
            [
                [sx, sy, sz], [sx, sy, -sz], [-sx, sy, sz], [-sx, sy, -sz],
                [sx, -sy, sz], [sx, -sy, -sz], [-sx, -sy, sz], [-sx, -sy, -sz],
            ]
        )
        return pts.T

    def transform(coords, RT):
        homo = np.vstack([coords, np.ones((1, coords.shape[1]), dtype=np.float32)])
        out = RT @ homo
        return out[:3, :] / out[3, :]

    def one_way(RT_a, RT_b, s_a, s_b):
        b1 = transform(bbox_3xN(s_a), RT_a)
        b2 = transform(bbox_3xN(s_b), RT_b)
        b1_max, b1_min = np.amax(b1, axis=0), np.amin(b1, axis=0)  # the bug: axis 0 of a [3, 8] array
        b2_max, b2_min = np.amax(b2, axis=0), np.amin(b2, axis=0)
        lo, hi = np.maximum(b1_min, b2_min), np.minimum(b1_max, b2_max)
        inter = 0 if np.amin(hi - lo) < 0 else np.prod(hi - lo)
        union = np.prod(b1_max - b1_min) + np.prod(b2_max - b2_min) - inter
        return inter / union

    sym = (class_name_1 in ["bottle", "bowl", "can"] and class_name_1 == class_name_2) or (
        class_name_1 == "mug" and class_name_1 == class_name_2 and handle_visibility == 0
    )
    if not sym:
        return one_way(RT_1, RT_2, scales_1, scales_2)
    best = 0
    for i in range(20):
        th = 2 * math.pi * i / float(20)
        Ry = np.array([[np.cos(th), 0, np.sin(th), 0], [0, 1, 0, 0], [-np.sin(th), 0, np.cos(th), 0], [0, 0, 0, 1]])
        best = max(best, one_way(RT_1 @ Ry, RT_2, scales_1, scales_2))
    return best


def halfspaces(sRT, scales):
    """(6, 4) scipy half-spaces ``A x + b <= 0`` of a box, built from R, t, s directly."""
    sR, t = sRT[:3, :3], sRT[:3, 3]
    s = np.cbrt(np.linalg.det(sR))
    R = sR / s
    rows = []
    for a in range(3):
        for sign in (1.0, -1.0):
            n = sign * R[:, a]
            rows.append(np.r_[n, -(n @ t + s * scales[a] / 2.0)])
    return np.array(rows)


def reference_iou(sRT_1, scales_1, sRT_2, scales_2) -> float:
    """IoU from the volume of scipy's half-space intersection (Qhull), boxes centred first."""
    c = 0.5 * (sRT_1[:3, 3] + sRT_2[:3, 3])
    A1, A2 = sRT_1.copy(), sRT_2.copy()
    A1[:3, 3] -= c
    A2[:3, 3] -= c
    H = np.vstack([halfspaces(A1, scales_1), halfspaces(A2, scales_2)])
    norm = np.linalg.norm(H[:, :3], axis=1)
    # Chebyshev centre: the point deepest inside, found by a linear programme.
    lp = linprog(np.r_[0, 0, 0, -1], A_ub=np.c_[H[:, :3], norm], b_ub=-H[:, 3], bounds=[(None, None)] * 3 + [(0, None)])
    v1 = np.linalg.det(sRT_1[:3, :3]) * np.prod(scales_1)
    v2 = np.linalg.det(sRT_2[:3, :3]) * np.prod(scales_2)
    if lp.status != 0 or lp.x[3] < 1e-9:
        return 0.0
    inter = ConvexHull(HalfspaceIntersection(H, lp.x[:3]).intersections).volume
    return inter / (v1 + v2 - inter)


def random_pairs(n: int, seed: int, spread: float = 0.06):
    rng = np.random.default_rng(seed)
    out = []
    for side in range(2):
        R = Rotation.random(n, random_state=seed * 7 + side).as_matrix()
        s = rng.uniform(0.05, 0.3, n)
        sc = rng.uniform(0.15, 1.0, (n, 3))
        sc /= np.linalg.norm(sc, axis=1, keepdims=True)
        T = np.tile(np.eye(4), (n, 1, 1))
        T[:, :3, :3] = s[:, None, None] * R
        T[:, :3, 3] = rng.uniform(-spread, spread, (n, 3)) + FAR
        out += [T, sc]
    return out


# --------------------------------------------------------------------------- known answers


@pytest.mark.parametrize("mode", ["exact", "nocs", "aabb"])
def test_identical_boxes_give_one(mode):
    sRT = box(Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix(), FAR, 0.2)
    scales = np.array([0.5, 0.7, 0.5]) / np.linalg.norm([0.5, 0.7, 0.5])
    assert iou_3d(sRT, scales, sRT, scales, mode=mode) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("mode", ["exact", "aabb"])
def test_disjoint_boxes_give_zero(mode):
    assert iou_3d(box(), CUBE, box(t=(3.0, 0.2, -0.1)), CUBE, mode=mode) == 0.0
    # Disjoint although the axis-aligned hulls overlap: only the exact mode sees the gap.
    a, b = box(rot_z(math.pi / 4)), box(rot_z(math.pi / 4), t=(1.1, 1.1, 0.0))
    if mode == "exact":
        assert iou_3d(a, CUBE, b, CUBE, mode=mode) == 0.0


@pytest.mark.parametrize("mode", ["exact", "aabb"])
def test_unit_cubes_offset_by_half_a_side(mode):
    for axis in range(3):
        t = np.zeros(3)
        t[axis] = 0.5
        assert iou_3d(box(), CUBE, box(t=t), CUBE, mode=mode) == pytest.approx(1 / 3, abs=1e-12)


@pytest.mark.parametrize("rot", [rot_x, rot_y, rot_z])
def test_cube_and_itself_rotated_45_degrees(rot):
    # The cross-section is a unit square and the same square turned by 45 degrees: a regular
    # octagon of area 2 (sqrt 2 - 1), so IoU = (sqrt 2 - 1) / (2 - sqrt 2) = 1 / sqrt 2.
    got = iou_3d(box(t=FAR), CUBE, box(rot(math.pi / 4), FAR), CUBE, mode="exact")
    assert got == pytest.approx(1 / math.sqrt(2), abs=1e-12)


def test_elongated_box_rotated_45_degrees_about_its_long_axis():
    scales = np.array([0.3, 0.9, 0.3]) / np.linalg.norm([0.3, 0.9, 0.3])
    a = box(rot_x(0.4), FAR, 0.25)
    b = box(rot_x(0.4) @ rot_y(math.pi / 4), FAR, 0.25)
    assert iou_3d(a, scales, b, scales, mode="exact") == pytest.approx(1 / math.sqrt(2), abs=1e-12)


def test_nested_concentric_boxes():
    R = Rotation.from_rotvec([0.2, 0.5, -0.1]).as_matrix()
    big, small = box(R, FAR, 0.3), box(R, FAR, 0.15)
    assert iou_3d(big, CUBE, small, CUBE, mode="exact") == pytest.approx(0.125, abs=1e-12)
    aligned_big, aligned_small = box(t=FAR, s=0.3), box(t=FAR, s=0.15)
    assert iou_3d(aligned_big, CUBE, aligned_small, CUBE, mode="aabb") == pytest.approx(0.125, abs=1e-12)
    nocs = iou_3d(big, CUBE, small, CUBE, mode="nocs")
    assert nocs == pytest.approx(nocs_literal_iou(big, small, CUBE, CUBE, 1, "camera", "camera"), abs=1e-12)
    assert abs(nocs - 0.125) > 0.01  # the literal NOCS value is not the volume ratio


def test_figure_3_7b_like_pair_exact_zero_nocs_not():
    scales = np.array([0.5, 0.7, 0.5]) / np.linalg.norm([0.5, 0.7, 0.5])
    gt = box(rot_x(0.2), (0.0, 0.05, 0.7), 0.15)
    pred = box(rot_x(0.2) @ rot_y(0.5), (0.15, 0.05, 0.72), 0.15)  # side by side, 15 cm apart
    assert iou_3d(pred, scales, gt, scales, mode="exact") == 0.0
    assert iou_3d(pred, scales, gt, scales, mode="aabb") == 0.0
    nocs = iou_3d(pred, scales, gt, scales, mode="nocs")
    assert nocs > 0.3
    assert nocs == pytest.approx(nocs_literal_iou(pred, gt, scales, scales, 1, "mug", "mug"), abs=1e-12)


def test_touching_boxes_give_zero():
    # Cubes of side 0.2 moved by exactly one side along box axes: face, edge, corner contact
    # and a face contact with the faces only partly overlapping.
    R = Rotation.from_rotvec([0.7, 0.1, -0.4]).as_matrix()
    base = box(R, FAR, 0.2)
    for offset in ([1, 0, 0], [1, 1, 0], [1, 1, 1], [1, 0.3, -0.2], [0, -1, 0.5]):
        other = box(R, FAR + 0.2 * (R @ np.asarray(offset, dtype=float)), 0.2)
        assert iou_3d(base, CUBE, other, CUBE, mode="exact") == pytest.approx(0.0, abs=1e-14)


def test_flush_nested_box_counts_shared_faces_once():
    # B fills the half of A with x > 0 and shares five of A's face planes (all but -x).
    R = Rotation.from_rotvec([0.3, 0.3, 0.3]).as_matrix()
    a = box(R, FAR, 1.0)
    b_scales = np.array([0.5, 1.0, 1.0]) / np.sqrt(3)
    b = box(R, FAR + R @ np.array([0.25, 0.0, 0.0]) / np.sqrt(3), 1.0)
    assert iou_3d(a, CUBE / np.sqrt(3), b, b_scales, mode="exact") == pytest.approx(0.5, abs=1e-12)


def test_zero_volume_boxes_give_zero():
    flat = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    assert iou_3d(box(t=FAR), flat, box(t=FAR), CUBE, mode="exact") == 0.0
    assert iou_3d(box(t=FAR), flat, box(t=FAR), flat, mode="exact") == 0.0
    assert iou_3d(box(t=FAR), flat, box(t=FAR), flat, mode="aabb") == 0.0
    # NOCS's "volume" is not a volume: it follows its own literal code here too.
    got = iou_3d(box(t=FAR), flat, box(t=FAR), flat, mode="nocs")
    assert got == nocs_literal_iou(box(t=FAR), box(t=FAR), flat, flat, 1, "camera", "camera")


def test_large_coordinates_lose_no_precision():
    A, sa, B, sb = random_pairs(200, seed=11)
    near = iou_3d_batch(A, sa, B, sb, mode="exact")
    shift = np.array([1.0e4, -3.0e3, 5.0e3])
    A2, B2 = A.copy(), B.copy()
    A2[:, :3, 3] += shift
    B2[:, :3, 3] += shift
    far = iou_3d_batch(A2, sa, B2, sb, mode="exact")
    assert np.max(np.abs(near - far)) < 1e-9
    assert np.mean(near > 0) > 0.5


def test_exact_iou_is_invariant_to_a_common_rigid_motion():
    A, sa, B, sb = random_pairs(300, seed=5)
    G = box(Rotation.from_rotvec([1.0, -2.0, 0.5]).as_matrix(), (0.3, -0.7, 2.0))
    base = iou_3d_batch(A, sa, B, sb, mode="exact")
    moved = iou_3d_batch(G @ A, sa, G @ B, sb, mode="exact")
    np.testing.assert_allclose(moved, base, atol=1e-12)


def test_iou_is_symmetric_in_its_arguments():
    A, sa, B, sb = random_pairs(300, seed=6)
    np.testing.assert_allclose(
        iou_3d_batch(A, sa, B, sb, mode="exact"), iou_3d_batch(B, sb, A, sa, mode="exact"), atol=1e-12
    )


# --------------------------------------------------------------------------- references


def test_exact_matches_halfspace_reference_on_random_pairs():
    A, sa, B, sb = random_pairs(2000, seed=1)
    got = iou_3d_batch(A, sa, B, sb, mode="exact")
    ref = np.array([reference_iou(A[i], sa[i], B[i], sb[i]) for i in range(len(A))])
    assert np.mean(ref > 0.05) > 0.3  # the sample really exercises overlaps
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


def test_exact_matches_analytic_overlap_of_coaxial_boxes():
    # Same orientation, offsets and sizes on a coarse grid: many coplanar, flush, touching,
    # nested and identical faces. The oracle is the 1-D overlap product in the box frame.
    rng = np.random.default_rng(3)
    n = 1500
    R = Rotation.random(n, random_state=4).as_matrix()
    ext1 = rng.integers(0, 5, (n, 3)) * 0.25 + 0.25
    ext2 = rng.integers(0, 5, (n, 3)) * 0.25 + 0.25
    c1 = rng.integers(-4, 5, (n, 3)) * 0.125
    c2 = rng.integers(-4, 5, (n, 3)) * 0.125
    ext2[:50], c2[:50] = ext1[:50], c1[:50]  # identical pairs
    lo = np.maximum(c1 - ext1 / 2, c2 - ext2 / 2)
    hi = np.minimum(c1 + ext1 / 2, c2 + ext2 / 2)
    inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
    ref = inter / (ext1.prod(1) + ext2.prod(1) - inter)
    s1, s2 = np.linalg.norm(ext1, axis=1), np.linalg.norm(ext2, axis=1)
    A = np.tile(np.eye(4), (n, 1, 1))
    B = A.copy()
    A[:, :3, :3] = s1[:, None, None] * R
    B[:, :3, :3] = s2[:, None, None] * R
    A[:, :3, 3] = np.einsum("nij,nj->ni", R, c1) + 0.7
    B[:, :3, 3] = np.einsum("nij,nj->ni", R, c2) + 0.7
    got = iou_3d_batch(A, ext1 / s1[:, None], B, ext2 / s2[:, None], mode="exact")
    assert np.mean((ref > 0) & (ref < 1)) > 0.3 and np.any(ref == 1)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


def test_exact_matches_reference_for_boxes_sharing_their_y_axis():
    # Rotated against each other about a common axis: the y faces are coplanar or parallel.
    rng = np.random.default_rng(8)
    n = 600
    A_list, B_list = [], []
    for i in range(n):
        base = Rotation.random(random_state=100 + i).as_matrix()
        A_list.append(box(base, FAR, 0.2))
        B_list.append(box(base @ rot_y(rng.uniform(0, math.pi)), FAR + base @ [rng.uniform(-0.05, 0.05), rng.choice([0.0, 0.03]), rng.uniform(-0.05, 0.05)], 0.2))
    A, B = np.array(A_list), np.array(B_list)
    sc = np.tile(np.array([0.5, 0.6, 0.6]) / np.linalg.norm([0.5, 0.6, 0.6]), (n, 1))
    got = iou_3d_batch(A, sc, B, sc, mode="exact")
    ref = np.array([reference_iou(A[i], sc[i], B[i], sc[i]) for i in range(n)])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


def test_nocs_mode_matches_literal_transcription():
    A, sa, B, sb = random_pairs(600, seed=2, spread=0.15)
    names = np.array(["bottle", "bowl", "camera", "can", "laptop", "mug"])
    rng = np.random.default_rng(9)
    cls = names[rng.integers(0, 6, len(A))]
    handle = rng.integers(0, 2, len(A))
    sym = np.isin(cls, ["bottle", "bowl", "can"]) | ((cls == "mug") & (handle == 0))
    got = iou_3d_batch(A, sa, B, sb, mode="nocs", symmetric=sym)
    ref = np.array([nocs_literal_iou(A[i], B[i], sa[i], sb[i], handle[i], cls[i], cls[i]) for i in range(len(A))])
    assert np.mean(ref > 0) > 0.5
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


def test_aabb_mode_is_iou_of_corner_hulls():
    A, sa, B, sb = random_pairs(300, seed=12)
    got = iou_3d_batch(A, sa, B, sb, mode="aabb")
    signs = np.array([[x, y, z] for x in (1, -1) for y in (1, -1) for z in (1, -1)], dtype=float)
    for i in range(len(A)):
        c1 = (A[i, :3, :3] @ (signs * sa[i] / 2).T).T + A[i, :3, 3]
        c2 = (B[i, :3, :3] @ (signs * sb[i] / 2).T).T + B[i, :3, 3]
        lo, hi = np.maximum(c1.min(0), c2.min(0)), np.minimum(c1.max(0), c2.max(0))
        inter = np.prod(np.clip(hi - lo, 0, None))
        union = np.prod(c1.max(0) - c1.min(0)) + np.prod(c2.max(0) - c2.min(0)) - inter
        assert got[i] == pytest.approx(inter / union, abs=1e-12)


@pytest.mark.parametrize("mode", ["exact", "aabb"])
def test_symmetric_takes_max_over_box_1_rotated_about_its_own_y(mode):
    A, sa, B, sb = random_pairs(100, seed=13)
    got = iou_3d_batch(A, sa, B, sb, mode=mode, symmetric=True)
    manual = np.max(
        [iou_3d_batch(A @ box(rot_y(2 * math.pi * i / 20)), sa, B, sb, mode=mode) for i in range(20)], axis=0
    )
    np.testing.assert_allclose(got, manual, atol=1e-12)
    assert np.all(got >= iou_3d_batch(A, sa, B, sb, mode=mode) - 1e-12)
    # A box turned by a grid angle about its own y axis is recovered exactly.
    turned = A @ box(rot_y(2 * math.pi * 3 / 20))
    np.testing.assert_allclose(iou_3d_batch(turned, sa, A, sa, mode=mode, symmetric=True), 1.0, atol=1e-12)


def test_single_and_batched_agree():
    A, sa, B, sb = random_pairs(20, seed=14)
    for mode in ("exact", "nocs", "aabb"):
        batch = iou_3d_batch(A, sa, B, sb, mode=mode, symmetric=np.arange(20) % 2 == 0)
        single = [iou_3d(A[i], sa[i], B[i], sb[i], mode=mode, symmetric=i % 2 == 0) for i in range(20)]
        np.testing.assert_allclose(batch, single, atol=0)
    assert iou_3d_batch(A[:0], sa[:0], B[:0], sb[:0], mode="exact").shape == (0,)


# --------------------------------------------------------------------------- bad input


def test_bad_input_raises_value_error_naming_the_culprit():
    good = box(t=FAR)
    with pytest.raises(ValueError, match="sRT_1.*shape"):
        iou_3d(np.eye(3), CUBE, good, CUBE, mode="exact")
    with pytest.raises(ValueError, match="scales_2.*shape"):
        iou_3d(good, CUBE, good, np.ones(4), mode="exact")
    nan = good.copy()
    nan[0, 3] = np.nan
    with pytest.raises(ValueError, match="sRT_2.*non-finite"):
        iou_3d(good, CUBE, nan, CUBE, mode="exact")
    with pytest.raises(ValueError, match="scales_1.*non-finite"):
        iou_3d(good, np.array([1.0, np.inf, 1.0]), good, CUBE, mode="exact")
    shear = good.copy()
    shear[0, 1] = 0.2
    with pytest.raises(ValueError, match="sRT_1.*not a scaled rotation"):
        iou_3d(shear, CUBE, good, CUBE, mode="nocs")
    stretch = good.copy()
    stretch[2, 2] = 2.0
    with pytest.raises(ValueError, match="not a scaled rotation"):
        iou_3d(good, CUBE, stretch, CUBE, mode="aabb")
    mirror = good.copy()
    mirror[0, 0] = -1.0
    with pytest.raises(ValueError, match="proper similarity"):
        iou_3d(mirror, CUBE, good, CUBE, mode="exact")
    last = good.copy()
    last[3, 0] = 0.5
    with pytest.raises(ValueError, match="last row"):
        iou_3d(last, CUBE, good, CUBE, mode="exact")
    with pytest.raises(ValueError, match="negative extent"):
        iou_3d(good, -CUBE, good, CUBE, mode="exact")
    with pytest.raises(ValueError, match="mode"):
        iou_3d(good, CUBE, good, CUBE, mode="obb")
    batch = np.stack([good, good, shear])
    with pytest.raises(ValueError, match=r"sRT_1\[2\]"):
        iou_3d_batch(batch, np.ones((3, 3)), batch[:1].repeat(3, 0), np.ones((3, 3)), mode="exact")
    with pytest.raises(ValueError, match="same length"):
        iou_3d_batch(batch[:2], np.ones((2, 3)), batch[:1], np.ones((1, 3)), mode="exact")
    with pytest.raises(ValueError, match="symmetric"):
        iou_3d_batch(batch[:2], np.ones((2, 3)), batch[:2], np.ones((2, 3)), mode="exact", symmetric=[True])
