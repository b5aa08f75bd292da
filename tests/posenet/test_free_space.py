"""A mug's handle from the free space round it (posenet.free_space), on a synthetic depth
image of a camera 0.8 m above a table, looking straight down."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from data.conventions import MUG_CLASS_ID, backproject
from data.rotations import vector_angle_deg
from posenet.free_space import free_space_handle, looks_down_on
from posenet.tabletop import Body, TabletopPrior, refine_on_pixels
from posenet.voting import VotedInstance

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
TABLE_Z = 0.8  # depth of the table (m)
N = np.array([0.0, 0.0, -1.0])  # table normal, toward the camera
RADIUS, HEIGHT, REACH = 0.04, 0.09, 0.025
PRIOR = TabletopPrior()


def handle_dir(yaw_deg: float) -> np.ndarray:
    a = math.radians(yaw_deg)
    return np.array([math.cos(a), math.sin(a), 0.0])


def mug_depth(axis_xy: tuple[float, float], yaw_deg: float | None) -> np.ndarray:
    """Depth image (480, 640) of the table with an upright mug whose axis stands at
    ``axis_xy`` (camera x, y on the table): the rim, the outer wall and the handle (pointing
    along ``yaw_deg``; None: no handle) give no depth, as SimKinect's edge filter leaves them
    seen from above; the inside bottom is seen 1 cm above the table."""
    v, u = np.mgrid[0:480, 0:640].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    depth = np.full(u.shape, TABLE_Z)
    blocked = np.zeros(u.shape, dtype=bool)
    axis = np.array([*axis_xy])
    for h in np.linspace(0.0, HEIGHT, 19):  # the ray at each height above the table
        xy = rays[..., :2] * (TABLE_Z - h) - axis
        r = np.linalg.norm(xy, axis=-1)
        blocked |= (r <= RADIUS + 0.004) & (r >= RADIUS - 0.008)  # rim and wall, with the edge band
        if yaw_deg is not None and 0.015 <= h <= 0.085:
            d = handle_dir(yaw_deg)[:2]
            along, across = xy @ d, xy @ np.array([-d[1], d[0]])
            blocked |= (along > RADIUS) & (along < RADIUS + REACH + 0.004) & (np.abs(across) < 0.009)
    inside = np.linalg.norm(rays[..., :2] * (TABLE_Z - 0.01) - axis, axis=-1) < RADIUS - 0.008
    depth[inside] = TABLE_Z - 0.01
    depth[blocked] = 0.0
    return depth.astype(np.float32)


def mug_body(axis_xy: tuple[float, float], x_dir: np.ndarray) -> Body:
    x = x_dir / np.linalg.norm(x_dir)
    return Body(axis=np.array([axis_xy[0], axis_xy[1], TABLE_Z]), radius=RADIUS, reach=REACH,
                R=np.stack([x, N, np.cross(x, N)], axis=1), height=HEIGHT, class_id=MUG_CLASS_ID)


@pytest.mark.parametrize("yaw_deg", [0.0, 65.0, 170.0, -100.0])
def test_the_handle_is_where_the_table_is_not_seen(yaw_deg):
    axis_xy = (0.05, -0.03)
    direction = free_space_handle(mug_body(axis_xy, handle_dir(yaw_deg + 90.0)), mug_depth(axis_xy, yaw_deg), K, PRIOR)
    assert direction is not None
    assert vector_angle_deg(direction, handle_dir(yaw_deg)) < 5.0


def test_no_handle_and_a_camera_that_does_not_look_down_give_no_answer():
    axis_xy = (0.05, -0.03)
    assert free_space_handle(mug_body(axis_xy, handle_dir(0.0)), mug_depth(axis_xy, None), K, PRIOR) is None
    far = mug_body((0.9, 0.0), handle_dir(0.0))  # seen 48 degrees off the table normal
    assert not looks_down_on(far, PRIOR) and looks_down_on(far, replace(PRIOR, free_space_max_tilt_deg=60.0))
    assert free_space_handle(far, mug_depth((0.9, 0.0), 0.0), K, PRIOR) is None


def test_the_pixel_pass_turns_a_mug_whose_points_show_no_handle_to_its_free_space():
    """Only the inside bottom has depth (below the body fit's pixels and inside the body, so
    no handle among the points): the free space sets the yaw, and without the depth image
    (or with ``free_space_max_tilt_deg`` 0) the box keeps its voted yaw."""
    axis_xy, yaw = (-0.04, 0.02), 130.0
    depth = mug_depth(axis_xy, yaw)
    xyz = backproject(depth, K)
    pixels = xyz[np.abs(depth - (TABLE_Z - 0.01)) < 1e-4]
    voted_x = handle_dir(yaw + 120.0)
    sRT, scales = mug_body(axis_xy, voted_x).box()
    mug = VotedInstance(class_id=MUG_CLASS_ID, score=0.9, sRT=sRT, scales=scales, point_indices=np.arange(10),
                        corners=np.zeros((8, 3)), table=np.array([*N, TABLE_Z]))

    def x_axis(inst: VotedInstance) -> np.ndarray:
        return inst.sRT[:3, 0] / np.linalg.norm(inst.sRT[:3, 0])

    (turned,) = refine_on_pixels([mug], [pixels], PRIOR, depth, K)
    assert vector_angle_deg(x_axis(turned), handle_dir(yaw)) < 5.0
    for kept in (refine_on_pixels([mug], [pixels], PRIOR)[0],
                 refine_on_pixels([mug], [pixels], replace(PRIOR, free_space_max_tilt_deg=0.0), depth, K)[0]):
        assert vector_angle_deg(x_axis(kept), voted_x) < 1.0
    with pytest.raises(ValueError, match="intrinsics"):
        refine_on_pixels([mug], [pixels], PRIOR, depth)


def test_bad_free_space_settings_are_refused_by_name():
    for field, value in (("free_space_heights", (0.5, 1.5)), ("free_space_max_tilt_deg", 95.0),
                         ("free_space_step_m", 0.0), ("free_space_bins", 4), ("free_space_band_m", -0.01)):
        with pytest.raises(ValueError, match=field):
            TabletopPrior(**{field: value})
