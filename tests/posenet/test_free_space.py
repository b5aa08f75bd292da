"""A mug's handle from the free space round it (posenet.free_space), on a synthetic depth
image of a camera 0.8 m above a table, looking straight down."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from top_down_mugs import TABLE_Z, K, N, handle_dir, mug_body, mug_depth, mugs_depth

from data.conventions import MUG_CLASS_ID, backproject
from data.rotations import vector_angle_deg
from posenet.free_space import free_space_handle, looks_down_on
from posenet.tabletop import TabletopPrior, refine_on_pixels
from posenet.voting import VotedInstance

PRIOR = TabletopPrior()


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


def test_a_touching_neighbour_is_not_taken_for_the_handle():
    """A handle-less mug touching a neighbour: seen through the gap, the neighbour's floor lies
    beyond the probes as the table does, but a centimetre above the table, so it is not free
    and the neighbour's azimuth takes no part; counting it free (the old test, kept by a
    huge ``free_space_table_tolerance_m``) makes the neighbour a handle."""
    axis_xy, neighbour = (0.0, 0.0), (2 * 0.04 + 0.004, 0.0)
    depth = mugs_depth([(axis_xy, None), (neighbour, None)])
    body = mug_body(axis_xy, handle_dir(90.0))
    assert free_space_handle(body, depth, K, PRIOR) is None
    old = free_space_handle(body, depth, K, replace(PRIOR, free_space_table_tolerance_m=10.0))
    assert old is not None and vector_angle_deg(old, handle_dir(0.0)) < 30.0
