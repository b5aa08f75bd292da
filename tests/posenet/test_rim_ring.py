"""A mug seen from above by the ring of dropped depth round its rim (posenet.rim_ring), the
axis correction it gives (posenet.tabletop.ring_body) and the mugs it recovers
(posenet.recover), on synthetic depth images of a camera looking straight down."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from top_down_mugs import HEIGHT, RADIUS, TABLE, TABLE_Z, K, N, handle_dir, mug_body, mugs_depth

from data.conventions import CATEGORY_IDS, MUG_CLASS_ID, backproject
from data.rotations import vector_angle_deg
from posenet.recover import recover_top_down_mugs
from posenet.rim_ring import fit_rim_ring, floor_seeds, looks_down, rim_axis
from posenet.tabletop import Body, TabletopPrior, body_of, inside_any_box, refine_on_pixels, ring_body
from posenet.voting import VotedInstance

PRIOR = TabletopPrior()
CAN = CATEGORY_IDS["can"]


def project(p: np.ndarray) -> np.ndarray:
    return np.array([K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]])


def heights(depth: np.ndarray) -> np.ndarray:
    return np.where(depth > 0, backproject(depth, K) @ N + TABLE_Z, np.inf)


def planar_distance(a: np.ndarray, b: np.ndarray) -> float:
    e = a - b
    return float(np.linalg.norm(e - (e @ N) * N))


def detection(body: Body, score: float = 0.9) -> VotedInstance:
    sRT, scales = body.box()
    return VotedInstance(class_id=body.class_id, score=score, sRT=sRT, scales=scales, point_indices=np.arange(5),
                         corners=np.zeros((8, 3)), table=TABLE.copy())


def can_body(axis_xy: tuple[float, float]) -> Body:
    return replace(mug_body(axis_xy, handle_dir(0.0)), reach=0.0, class_id=CAN)


@pytest.mark.parametrize("axis_xy", [(0.0, 0.0), (0.08, -0.05), (-0.06, 0.07)])
def test_the_ring_gives_the_axis_from_a_guess_a_centimetre_off(axis_xy):
    depth = mugs_depth([(axis_xy, 40.0)], walls_seen=True)
    rim = np.array([*axis_xy, TABLE_Z - HEIGHT])
    guess = project(rim + np.array([0.01, -0.006, 0.0]))
    ring = fit_rim_ring(depth, guess, 0.8 * K[0, 0] * RADIUS / rim[2])
    assert ring is not None and ring.coverage >= 0.9
    axis, rim_radius = rim_axis(ring, HEIGHT, K, N, TABLE_Z)
    assert planar_distance(axis, np.array([*axis_xy, TABLE_Z])) < 0.003
    assert abs(axis[2] - TABLE_Z) < 1e-9  # on the table
    assert abs(rim_radius - (RADIUS - 0.002)) < 0.002  # the middle of the band of dropped pixels


def test_no_ring_where_the_depth_is_all_valid():
    depth = np.full((480, 640), TABLE_Z, dtype=np.float32)
    assert fit_rim_ring(depth, np.array([320.0, 240.0]), 40.0) is None


def test_floors_are_the_walled_in_patches_near_the_table():
    """Two mugs give two seeds, on their floors (the part of it that the near wall leaves in
    sight); the table (the image's edge) and a can's top (valid, far above the table) none."""
    mugs = [((0.0, 0.0), 0.0), ((0.1, 0.04), None)]
    depth = mugs_depth(mugs, walls_seen=True)
    xyz = backproject(depth, K)
    top = np.linalg.norm(xyz[..., :2] / np.maximum(xyz[..., 2:], 1e-9) * (TABLE_Z - 0.1) - [-0.15, -0.1], axis=-1) < 0.03
    depth[top] = TABLE_Z - 0.1  # a can's top, 10 cm up
    seeds = floor_seeds(depth, heights(depth), K, PRIOR)
    assert len(seeds) == 2
    for (axis_xy, _), (centre, radius) in zip(mugs, sorted(seeds, key=lambda s: s[0][0]), strict=True):
        floor = project(np.array([*axis_xy, TABLE_Z - 0.01]))
        assert np.linalg.norm(centre - floor) < 0.3 * K[0, 0] * RADIUS / TABLE_Z
        assert 0.5 * K[0, 0] * RADIUS / TABLE_Z < radius < K[0, 0] * RADIUS / TABLE_Z


def test_a_mug_axis_far_from_its_ring_moves_to_it_and_a_near_one_stays():
    axis_xy = (0.08, 0.03)
    depth = mugs_depth([(axis_xy, 0.0)], walls_seen=True)
    off = mug_body((axis_xy[0] - 0.012, axis_xy[1] + 0.004), handle_dir(0.0))
    moved = ring_body(off, TABLE, depth, K, PRIOR)
    assert moved is not None and planar_distance(moved.axis, np.array([*axis_xy, TABLE_Z])) < 0.003
    assert ring_body(mug_body(axis_xy, handle_dir(0.0)), TABLE, depth, K, PRIOR) is None  # within ring_min_shift_m
    assert ring_body(off, TABLE, depth, K, replace(PRIOR, ring_max_tilt_deg=0.0)) is None
    assert not looks_down(N, 0.0) and looks_down(N, 1.0)


def test_the_pixel_pass_turns_an_off_axis_mug_to_its_handle_from_the_ring_axis():
    """The voted axis is 1.5 cm off toward the handle (what a fit to a mug's inside gives):
    the ring puts it back, and the free space then finds the handle."""
    axis_xy, yaw = (-0.05, 0.04), 200.0
    depth = mugs_depth([(axis_xy, yaw)], walls_seen=True)
    xyz = backproject(depth, K)
    pixels = xyz[np.abs(depth - (TABLE_Z - 0.01)) < 1e-4]
    voted = detection(mug_body(tuple(np.array(axis_xy) + 0.015 * handle_dir(yaw)[:2]), handle_dir(yaw + 90.0)))
    (out,) = refine_on_pixels([voted], [pixels], PRIOR, depth, K)
    body = body_of(out.sRT, out.scales, MUG_CLASS_ID)
    assert planar_distance(body.axis, np.array([*axis_xy, TABLE_Z])) < 0.003
    assert vector_angle_deg(body.R[:, 0], handle_dir(yaw)) < 5.0


def labelled(depth: np.ndarray, instances: list[VotedInstance]) -> tuple[np.ndarray, np.ndarray]:
    """Pixel labels (each detection's pixels: the valid ones inside its box) and points."""
    points = backproject(depth, K).astype(np.float64)
    labels = np.zeros(depth.shape, dtype=np.int64)
    for k, inst in enumerate(instances):
        mine = (depth > 0) & (labels == 0)
        mine[mine] = inside_any_box(points[mine], [inst], 0.0)
        labels[mine] = k + 1
    return labels, points


def test_a_mug_no_detection_holds_is_recovered_with_its_handle():
    mug_xy, yaw = (0.1, -0.06), -60.0
    depth = mugs_depth([(mug_xy, yaw)], walls_seen=True)
    can = detection(can_body((-0.12, 0.08)))
    labels, points = labelled(depth, [can])
    out, new_labels, origins = recover_top_down_mugs([can], labels, points, depth, K, PRIOR)
    assert len(out) == 2 and out[0] is can and origins == [0, None]
    mug = out[1]
    body = body_of(mug.sRT, mug.scales, MUG_CLASS_ID)
    assert mug.class_id == MUG_CLASS_ID and mug.score == PRIOR.ring_score and len(mug.point_indices) == 0
    assert planar_distance(body.axis, np.array([*mug_xy, TABLE_Z])) < 0.003
    assert abs(body.radius - RADIUS) < 0.003
    assert vector_angle_deg(body.R[:, 0], handle_dir(yaw)) < 5.0
    assert np.allclose(mug.corners.mean(0), mug.sRT[:3, 3])
    assert (new_labels == 2).sum() > 100 and np.array_equal(new_labels == 1, labels == 1)
    off, _, _ = recover_top_down_mugs([can], labels, points, depth, K, replace(PRIOR, ring_recover=False))
    assert off == [can]


def test_a_held_mug_is_left_and_a_piece_of_one_is_replaced():
    mug_xy = (0.02, 0.05)
    depth = mugs_depth([(mug_xy, 90.0)], walls_seen=True)
    held = detection(mug_body((mug_xy[0] + 0.004, mug_xy[1]), handle_dir(90.0)))
    labels, points = labelled(depth, [held])
    out, same, _ = recover_top_down_mugs([held], labels, points, depth, K, PRIOR)
    assert out == [held] and np.array_equal(same, labels)
    piece = detection(replace(mug_body((mug_xy[0] + 0.03, mug_xy[1]), handle_dir(0.0)), radius=0.01, reach=0.0), 0.7)
    labels, points = labelled(depth, [piece])
    out, new_labels, origins = recover_top_down_mugs([piece], labels, points, depth, K, PRIOR)
    assert len(out) == 1 and out[0] is not piece and out[0].score == 0.7 and origins == [None]
    assert planar_distance(body_of(out[0].sRT, out[0].scales, MUG_CLASS_ID).axis, np.array([*mug_xy, TABLE_Z])) < 0.003
    assert (new_labels == 1).sum() > (labels == 1).sum()


def test_bad_ring_settings_are_refused_by_name():
    for field, value in (("ring_min_coverage", 1.5), ("ring_max_tilt_deg", 95.0), ("ring_radius_range_m", (0.05, 0.03)),
                         ("ring_reach_m", 0.0), ("ring_score", -0.1), ("free_space_table_tolerance_m", 0.0)):
        with pytest.raises(ValueError, match=field):
            TabletopPrior(**{field: value})
