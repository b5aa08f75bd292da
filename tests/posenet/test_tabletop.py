"""The tabletop prior (posenet.tabletop) on a synthetic mug and bottle seen by a camera above a table."""

from __future__ import annotations

import math
from dataclasses import asdict, replace

import numpy as np
import pytest

from data.conventions import CATEGORY_IDS, MUG_CLASS_ID, look_at_opencv
from data.rotations import vector_angle_deg
from posenet.tabletop import TabletopPrior, apply_tabletop_prior, refine_on_pixels, rotation_taking
from posenet.voting import VotedInstance, VotingConfig, with_tabletop

UP = np.array([0.0, 0.0, 1.0])
EYE = np.array([0.0, -0.55, 0.55])  # 45 deg above the table, looking at the origin
T_WC = look_at_opencv(EYE, (0.0, 0.0, 0.0))
R_CW, t_CW = T_WC[:3, :3].T, -T_WC[:3, :3].T @ T_WC[:3, 3]

RADIUS, HEIGHT, REACH = 0.04, 0.09, 0.025  # mug body radius, height, handle reach (metres)
# These synthetic points lie on the true surfaces: no sensor gain, the fit is the truth.
EXACT = TabletopPrior(radius_gain=(), reach_gain=1.0)


def to_camera(p_world: np.ndarray) -> np.ndarray:
    return p_world @ R_CW.T + t_CW


def table_points(rng: np.random.Generator, n: int = 400) -> np.ndarray:
    xy = rng.uniform(-0.25, 0.25, size=(n, 2))
    return np.column_stack([xy, np.zeros(n)])


def mug_points(axis_xy: np.ndarray, handle_yaw: float, handle_seen: bool, rng: np.random.Generator) -> np.ndarray:
    """World points of an upright mug's surface that face the camera, plus its handle's
    points when ``handle_seen``."""
    a = rng.uniform(0, 2 * math.pi, 3000)
    z = rng.uniform(0.0, HEIGHT, 3000)
    normal = np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)])
    body = np.column_stack([axis_xy[0] + RADIUS * np.cos(a), axis_xy[1] + RADIUS * np.sin(a), z])
    body = body[np.einsum("ij,ij->i", normal, EYE - body) > 0][:150]
    if not handle_seen:
        return body
    d = np.array([math.cos(handle_yaw), math.sin(handle_yaw), 0.0])
    r = rng.uniform(RADIUS + 0.008, RADIUS + REACH, 20)
    hz = rng.uniform(0.02, 0.07, 20)
    handle = np.column_stack([axis_xy[0] + r * d[0], axis_xy[1] + r * d[1], hz])
    return np.vstack([body, handle])


def mug_box(axis_xy: np.ndarray, yaw: float, tilt_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame ``(sRT, scales)`` of the mug's box (handle along canonical x), with its
    yaw ``yaw`` and tilted by ``tilt_deg`` about world x."""
    x = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    R_w = np.stack([x, UP, np.cross(x, UP)], axis=1)
    c = math.cos(math.radians(tilt_deg))
    s = math.sin(math.radians(tilt_deg))
    R_w = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ R_w
    centre = np.array([axis_xy[0], axis_xy[1], HEIGHT / 2]) + 0.5 * REACH * x
    extents = np.array([2 * RADIUS + REACH, HEIGHT, 2 * RADIUS])
    scale = float(np.linalg.norm(extents))
    sRT = np.eye(4)
    sRT[:3, :3] = scale * (R_CW @ R_w)
    sRT[:3, 3] = to_camera(centre)
    return sRT, extents / scale


def sample(points_world: np.ndarray, class_id: int, rng: np.random.Generator):
    table = table_points(rng)
    xyz = to_camera(np.vstack([table, points_world]))
    labels = np.concatenate([np.zeros(len(table), dtype=np.int64), np.full(len(points_world), class_id)])
    return xyz, labels, np.arange(len(table), len(xyz))


def instance(class_id: int, sRT: np.ndarray, scales: np.ndarray, idx: np.ndarray) -> VotedInstance:
    return VotedInstance(class_id=class_id, score=0.9, sRT=sRT, scales=scales, point_indices=idx,
                         corners=np.zeros((8, 3)))


def world_axes(sRT: np.ndarray) -> np.ndarray:
    R_c = sRT[:3, :3] / np.linalg.norm(sRT[:3, 0])
    return T_WC[:3, :3] @ R_c


def world_centre(sRT: np.ndarray) -> np.ndarray:
    return T_WC[:3, :3] @ sRT[:3, 3] + T_WC[:3, 3]


@pytest.mark.parametrize("handle_yaw_deg", [0.0, 70.0, 150.0, -120.0])
def test_a_tilted_mug_turned_upright_points_at_its_seen_handle(handle_yaw_deg):
    rng = np.random.default_rng(1)
    axis_xy = np.array([0.03, 0.02])
    yaw = math.radians(handle_yaw_deg)
    xyz, labels, idx = sample(mug_points(axis_xy, yaw, True, rng), MUG_CLASS_ID, rng)
    sRT, scales = mug_box(axis_xy, yaw + math.radians(100.0), tilt_deg=12.0)  # wrong yaw, leaning
    (out,) = apply_tabletop_prior([instance(MUG_CLASS_ID, sRT, scales, idx)], xyz, labels, EXACT)
    axes = world_axes(out.sRT)
    assert vector_angle_deg(axes[:, 1], UP) < 1.0
    assert vector_angle_deg(axes[:, 0], np.array([math.cos(yaw), math.sin(yaw), 0.0])) < 10.0
    truth, _ = mug_box(axis_xy, yaw)
    assert np.linalg.norm(world_centre(out.sRT) - world_centre(truth)) < 0.006
    np.testing.assert_allclose(out.scales * np.linalg.norm(out.sRT[:3, 0]),
                               scales * np.linalg.norm(sRT[:3, 0]), rtol=0.06)  # the true extents (a band
    # that holds handle points fits a little wide)
    assert out.score == 0.9 and out.point_indices is idx
    assert out.table is not None and abs(out.table[:3] @ out.sRT[:3, 3] + out.table[3]) == pytest.approx(HEIGHT / 2,
                                                                                                        abs=0.003)


def test_a_mug_whose_handle_is_hidden_gets_it_behind_the_body():
    rng = np.random.default_rng(2)
    axis_xy = np.array([0.0, 0.05])
    xyz, labels, idx = sample(mug_points(axis_xy, 0.0, False, rng), MUG_CLASS_ID, rng)
    sRT, scales = mug_box(axis_xy, math.radians(-90.0))  # handle toward the camera: wrong
    (out,) = apply_tabletop_prior([instance(MUG_CLASS_ID, sRT, scales, idx)], xyz, labels, EXACT)
    away = np.array([axis_xy[0], axis_xy[1], 0.0]) - np.array([EYE[0], EYE[1], 0.0])
    assert vector_angle_deg(world_axes(out.sRT)[:, 0], away) < 5.0


def test_a_box_leaning_past_the_limit_is_left_as_voted_and_inputs_are_not_changed():
    rng = np.random.default_rng(3)
    axis_xy = np.array([0.0, 0.0])
    xyz, labels, idx = sample(mug_points(axis_xy, 0.0, True, rng), MUG_CLASS_ID, rng)
    sRT, scales = mug_box(axis_xy, 0.0, tilt_deg=45.0)
    inst = instance(MUG_CLASS_ID, sRT, scales, idx)
    before = sRT.copy()
    (out,) = apply_tabletop_prior([inst], xyz, labels, TabletopPrior(max_tilt_deg=30.0))
    assert out is inst and out.table is None
    (turned,) = apply_tabletop_prior([inst], xyz, labels, TabletopPrior(max_tilt_deg=60.0))
    assert vector_angle_deg(world_axes(turned.sRT)[:, 1], UP) < 1.0
    np.testing.assert_array_equal(inst.sRT, before)


def test_a_bottle_stands_on_the_table_and_is_as_tall_as_its_top_points():
    """A symmetric box keeps its yaw freedom; its base moves onto the plane and its height
    grows to the seen top (98 % quantile) when voted too short."""
    rng = np.random.default_rng(4)
    bottle = CATEGORY_IDS["bottle"]
    a = rng.uniform(-math.pi / 2, math.pi / 2, 300)
    z = rng.uniform(0.0, 0.2, 300)
    pts = np.column_stack([0.03 * np.cos(a), -0.03 * np.abs(np.sin(a)), z])
    xyz, labels, idx = sample(pts, bottle, rng)
    extents = np.array([0.06, 0.15, 0.06])  # voted 5 cm too short, and floating 2 cm up
    s = float(np.linalg.norm(extents))
    sRT = np.eye(4)
    sRT[:3, :3] = s * (R_CW @ rotation_taking(UP, np.array([0.1, 0.0, 1.0]) / math.hypot(0.1, 1.0))
                       @ np.stack([[1, 0, 0], UP, [0, -1, 0]], axis=1))
    sRT[:3, 3] = to_camera(np.array([0.0, 0.0, 0.095]))
    (out,) = apply_tabletop_prior([instance(bottle, sRT, extents / s, idx)], xyz, labels, EXACT)
    ext = out.scales * np.linalg.norm(out.sRT[:3, 0])
    assert ext[1] == pytest.approx(np.quantile(pts[:, 2], 0.98), abs=0.003)
    assert world_centre(out.sRT)[2] == pytest.approx(ext[1] / 2, abs=0.002)
    assert vector_angle_deg(world_axes(out.sRT)[:, 1], UP) < 1.0


def test_without_a_table_the_detections_are_returned_as_they_are():
    rng = np.random.default_rng(5)
    axis_xy = np.array([0.0, 0.0])
    pts = to_camera(mug_points(axis_xy, 0.0, True, rng))
    sRT, scales = mug_box(axis_xy, 1.0, tilt_deg=10.0)
    inst = instance(MUG_CLASS_ID, sRT, scales, np.arange(len(pts)))
    labels = np.full(len(pts), MUG_CLASS_ID)
    assert apply_tabletop_prior([inst], pts, labels, TabletopPrior())[0] is inst


def test_the_voting_config_carries_the_prior_through_a_bundle_dict():
    cfg = VotingConfig(tabletop={"max_tilt_deg": 20.0})
    assert cfg.tabletop == TabletopPrior(max_tilt_deg=20.0)
    assert VotingConfig(**asdict(cfg)) == cfg
    assert with_tabletop(VotingConfig(), "on").tabletop == TabletopPrior()
    assert with_tabletop(cfg, "on").tabletop == TabletopPrior()  # "on": this package's defaults
    assert with_tabletop(cfg, "off").tabletop is None
    assert with_tabletop(cfg, "bundle") is cfg
    with pytest.raises(ValueError, match="tabletop"):
        with_tabletop(cfg, "yes")
    with pytest.raises(ValueError, match="max_tilt_deg"):
        VotingConfig(tabletop={"max_tilt_deg": 0.0})
    with pytest.raises(TypeError):
        VotingConfig(tabletop={"max_tilt": 20.0})
    gains = TabletopPrior(radius_gain={"can": 1.2, "bowl": 1.1})
    assert gains.gain_of(CATEGORY_IDS["can"]) == 1.2 and gains.gain_of(MUG_CLASS_ID) == 1.0
    assert TabletopPrior(**asdict(gains)) == gains  # stored as (name, gain) pairs, as a bundle does
    with pytest.raises(ValueError, match="radius_gain"):
        TabletopPrior(radius_gain={"cup": 1.1})
    assert TabletopPrior(**{**asdict(TabletopPrior()), "handle_heights": [0.1, 1.02]}) == TabletopPrior()  # lists
    with pytest.raises(ValueError, match="handle_heights"):
        TabletopPrior(handle_heights=(0.5, 0.2))


def test_full_resolution_points_find_the_handle_the_sample_missed():
    """The sample shows no handle (the mug is turned away from the camera); the dense
    points of the same mug do, and :func:`refine_on_pixels` turns the box to them."""
    rng = np.random.default_rng(6)
    axis_xy = np.array([0.02, 0.0])
    yaw = math.radians(35.0)
    xyz, labels, idx = sample(mug_points(axis_xy, yaw, False, rng), MUG_CLASS_ID, rng)
    sRT, scales = mug_box(axis_xy, yaw + math.radians(120.0))
    (upright,) = apply_tabletop_prior([instance(MUG_CLASS_ID, sRT, scales, idx)], xyz, labels, EXACT)
    handle_dir = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    assert vector_angle_deg(world_axes(upright.sRT)[:, 0], handle_dir) > 30.0
    dense = to_camera(np.vstack([mug_points(axis_xy, yaw, True, rng) for _ in range(3)]))
    (turned,) = refine_on_pixels([upright], [dense], EXACT)
    assert vector_angle_deg(world_axes(turned.sRT)[:, 0], handle_dir) < 10.0
    assert vector_angle_deg(world_axes(turned.sRT)[:, 1], UP) < 1.0
    truth, _ = mug_box(axis_xy, yaw)
    assert np.linalg.norm(world_centre(turned.sRT) - world_centre(truth)) < 0.008
    # Too few dense points, or a box the prior did not set on the table: returned as they are.
    assert refine_on_pixels([upright], [dense[:5]], EXACT)[0] is upright
    voted = instance(MUG_CLASS_ID, sRT, scales, idx)
    assert refine_on_pixels([voted], [dense], EXACT)[0] is voted
    with pytest.raises(ValueError, match="point sets"):
        refine_on_pixels([upright], [], EXACT)


def can_points(axis_xy: np.ndarray, radius: float, height: float, rng: np.random.Generator,
               neck: tuple[float, float] | None = None) -> np.ndarray:
    """World points of an upright cylinder's side facing the camera; with ``neck`` = (radius,
    from height) a bottle's narrower neck above that height."""
    a = rng.uniform(0, 2 * math.pi, 4000)
    z = rng.uniform(0.0, height, 4000)
    r = np.full_like(z, radius) if neck is None else np.where(z > neck[1], neck[0], radius)
    p = np.column_stack([axis_xy[0] + r * np.cos(a), axis_xy[1] + r * np.sin(a), z])
    normal = np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)])
    return p[np.einsum("ij,ij->i", normal, EYE - p) > 0][:200]


def upright_box_world(axis_xy: np.ndarray, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    extents = np.array([width, height, width])
    s = float(np.linalg.norm(extents))
    sRT = np.eye(4)
    sRT[:3, :3] = s * (R_CW @ np.stack([[1.0, 0, 0], UP, [0, -1.0, 0]], axis=1))
    sRT[:3, 3] = to_camera(np.array([axis_xy[0], axis_xy[1], height / 2]))
    return sRT, extents / s


@pytest.mark.parametrize("neck", [None, (0.012, 0.14)])
def test_a_narrow_off_centre_box_gets_the_width_and_axis_of_its_points(neck):
    """A can (or a bottle, whose neck is narrower than its body) voted 25 % too narrow and
    1.5 cm off its axis takes the widest radius and the axis of the points it holds."""
    rng = np.random.default_rng(7)
    axis_xy, radius, height = np.array([0.01, 0.03]), 0.033, 0.2
    class_id = CATEGORY_IDS["can" if neck is None else "bottle"]
    xyz, labels, idx = sample(can_points(axis_xy, radius, height, rng, neck), class_id, rng)
    sRT, scales = upright_box_world(axis_xy + np.array([0.015, 0.0]), 0.75 * 2 * radius, height)
    (out,) = apply_tabletop_prior([instance(class_id, sRT, scales, idx)], xyz, labels, EXACT)
    ext = out.scales * np.linalg.norm(out.sRT[:3, 0])
    assert ext[0] == pytest.approx(2 * radius, rel=0.03) and ext[2] == pytest.approx(2 * radius, rel=0.03)
    assert np.linalg.norm(world_centre(out.sRT)[:2] - axis_xy) < 0.002
    # No fit: the voted width stays; a fit that goes past radius_range of the voted width, too.
    for prior in (TabletopPrior(fit_body=False), TabletopPrior(radius_range=(0.9, 1.1))):
        (kept,) = apply_tabletop_prior([instance(class_id, sRT, scales, idx)], xyz, labels, prior)
        assert kept.scales * np.linalg.norm(kept.sRT[:3, 0]) == pytest.approx(scales * np.linalg.norm(sRT[:3, 0]))


def test_the_radius_gain_widens_the_body_and_moves_its_axis_away_from_the_camera():
    """The gain stands for the sensor's rounded-off silhouettes: radius times the class's
    gain, the axis pushed back along the line of sight (in the table plane) by
    ``axis_shift_gain`` times the radius added."""
    rng = np.random.default_rng(8)
    axis_xy, radius, height = np.array([0.0, 0.0]), 0.03, 0.12
    can = CATEGORY_IDS["can"]
    xyz, labels, idx = sample(can_points(axis_xy, radius, height, rng), can, rng)
    sRT, scales = upright_box_world(axis_xy, 2 * radius, height)
    prior = TabletopPrior(radius_gain={"can": 1.1}, axis_shift_gain=2.0)
    (out,) = apply_tabletop_prior([instance(can, sRT, scales, idx)], xyz, labels, prior)
    ext = out.scales * np.linalg.norm(out.sRT[:3, 0])
    assert ext[2] == pytest.approx(1.1 * 2 * radius, rel=0.02)
    back = np.array([0.0, 1.0])  # the camera looks along +y (world) at the origin
    shift = world_centre(out.sRT)[:2] - axis_xy
    in_plane = math.cos(math.radians(45.0))  # the camera is 45 deg above the table
    assert shift @ back == pytest.approx(2.0 * 0.1 * radius * in_plane, abs=0.001)
    assert abs(shift[0]) < 0.0015
    # The pixel pass fits the same surface again: the gain is applied to its fit once, not twice.
    pixels = to_camera(np.vstack([can_points(axis_xy, radius, height, rng) for _ in range(4)]))
    (again,) = refine_on_pixels([out], [pixels], prior)
    assert again.scales * np.linalg.norm(again.sRT[:3, 0]) == pytest.approx(ext, rel=0.02)
    assert np.linalg.norm(world_centre(again.sRT) - world_centre(out.sRT)) < 0.0015


def test_the_body_fit_is_for_bodies_of_revolution_only():
    """A laptop (or any class not in ``body_classes``) set upright keeps its voted width."""
    rng = np.random.default_rng(9)
    axis_xy, radius, height = np.array([0.0, 0.02]), 0.03, 0.1
    laptop = CATEGORY_IDS["laptop"]
    xyz, labels, idx = sample(can_points(axis_xy, radius, height, rng), laptop, rng)
    sRT, scales = upright_box_world(axis_xy, 0.75 * 2 * radius, height)
    (out,) = apply_tabletop_prior([instance(laptop, sRT, scales, idx)], xyz, labels, EXACT)
    assert out.table is not None
    ext = out.scales * np.linalg.norm(out.sRT[:3, 0])
    assert ext[[0, 2]] == pytest.approx(0.75 * 2 * radius)
    assert EXACT.fits_body(CATEGORY_IDS["can"]) and not EXACT.fits_body(laptop)
    with pytest.raises(ValueError, match="body_classes"):
        TabletopPrior(body_classes=("cup",))


def test_the_table_points_a_detection_holds_take_no_part_in_the_body_fit():
    """The pixel pass gives a detection the pixels nearest its points, table pixels round its
    foot among them: points below ``body_min_height_m`` are left out of the body fit, which
    otherwise widens the body and moves its axis toward the table it was given."""
    rng = np.random.default_rng(10)
    axis_xy, radius, height = np.array([0.0, 0.02]), 0.03, 0.1
    can = CATEGORY_IDS["can"]
    xyz, labels, idx = sample(can_points(axis_xy, radius, height, rng), can, rng)
    sRT, scales = upright_box_world(axis_xy, 2 * radius, height)
    (voted,) = apply_tabletop_prior([instance(can, sRT, scales, idx)], xyz, labels, EXACT)
    a = rng.uniform(-0.5 * math.pi, 0.5 * math.pi, 600)  # a half ring of table on one side of the can
    r = rng.uniform(radius + 0.005, radius + 0.03, 600)
    table = np.column_stack([axis_xy[0] + r * np.cos(a), axis_xy[1] + r * np.sin(a), np.full(600, 0.002)])
    pixels = to_camera(np.vstack([can_points(axis_xy, radius, height, rng) for _ in range(3)] + [table]))
    for prior, fits in ((EXACT, True), (replace(EXACT, body_min_height_m=0.0), False)):
        (out,) = refine_on_pixels([voted], [pixels], prior)
        width = (out.scales * np.linalg.norm(out.sRT[:3, 0]))[2]
        axis_error = float(np.linalg.norm(world_centre(out.sRT)[:2] - axis_xy))
        assert (width == pytest.approx(2 * radius, rel=0.03) and axis_error < 0.002) == fits, (width, axis_error)
    with pytest.raises(ValueError, match="body_min_height_m"):
        TabletopPrior(body_min_height_m=-0.01)


def test_a_mug_voted_without_a_handle_reach_still_finds_its_handle():
    """A box voted with x and z extents alike (no reach beyond the body) would search for the
    handle nowhere; ``min_reach_ratio`` gives the search the shortest handle's reach."""
    rng = np.random.default_rng(8)
    axis_xy = np.array([0.0, 0.03])
    yaw = math.radians(60.0)
    xyz, labels, idx = sample(mug_points(axis_xy, yaw, True, rng), MUG_CLASS_ID, rng)
    sRT, scales = upright_box_world(axis_xy, 2 * RADIUS, HEIGHT)  # a body, no handle, x toward world x
    handle_dir = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    for ratio, finds in ((0.3, True), (0.0, False)):
        (out,) = apply_tabletop_prior([instance(MUG_CLASS_ID, sRT, scales, idx)], xyz, labels,
                                      replace(EXACT, min_reach_ratio=ratio))
        assert (vector_angle_deg(world_axes(out.sRT)[:, 0], handle_dir) < 10.0) is finds, ratio
    with pytest.raises(ValueError, match="min_reach_ratio"):
        TabletopPrior(min_reach_ratio=-0.1)
