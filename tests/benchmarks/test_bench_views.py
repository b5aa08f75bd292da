"""bench_views' up-axis columns: the camera elevation, the up-axis error and its lean."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.bench_views import up_axis_row
from data.conventions import make_sRT, rot_x
from posenet.frame_errors import matched_errors
from posenet.metrics.results_io import FrameResult


def _frame(gt_R: np.ndarray, pred_R: np.ndarray) -> FrameResult:
    t = [0.0, 0.0, 0.8]
    return FrameResult(
        gt_class_ids=np.array([4]),
        gt_RTs=make_sRT(gt_R, t, 0.2)[None],
        gt_scales=np.array([[0.5, 0.7, 0.5]]),
        pred_class_ids=np.array([4]),
        pred_scores=np.array([0.9]),
        pred_RTs=make_sRT(pred_R, t, 0.2)[None],
        pred_scales=np.array([[0.5, 0.7, 0.5]]),
    )


@pytest.mark.parametrize("lean_deg", [10.0, -6.0])
def test_lean_toward_the_image_top_seen_from_above(lean_deg):
    """Seen from straight above (canonical y toward the camera, -z), a prediction whose up
    axis is turned toward camera -y by ``lean`` reads elevation 90 and error |lean|."""
    looking_down = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # canonical y -> camera -z
    lean = np.radians(lean_deg)
    e = matched_errors([_frame(looking_down, rot_x(-lean) @ looking_down)])  # -x rotation: toward -y
    elevation, err, tilt = up_axis_row(e)
    assert elevation == pytest.approx(90.0)
    assert err == pytest.approx(abs(lean_deg), abs=1e-6)
    assert tilt == pytest.approx(lean_deg, abs=1e-6)


def test_mug_handle_yaw_and_box_width_per_class():
    """A mug predicted with its handle turned 90 degrees about the up axis and boxes half as
    wide: the per-class table reads yaw 90 and width 0.5."""
    from benchmarks.bench_views import per_class_lines
    from data.conventions import rot_y

    upright = np.eye(3)
    t = [0.0, 0.0, 0.8]
    frame = FrameResult(
        gt_class_ids=np.array([6]),
        gt_RTs=make_sRT(upright, t, 0.2)[None],
        gt_scales=np.array([[0.6, 0.5, 0.6]]),
        gt_handle_visibility=np.array([True]),
        pred_class_ids=np.array([6]),
        pred_scores=np.array([0.9]),
        pred_RTs=make_sRT(rot_y(np.pi / 2), t, 0.2)[None],
        pred_scales=np.array([[0.3, 0.5, 0.3]]),
    )
    e = matched_errors([frame])
    assert abs(e["yaw_err"][0]) == pytest.approx(90.0)
    assert e["width_ratio"][0] == pytest.approx(0.5)
    assert per_class_lines(e)[2] == "| mug | 1 | 1 | 0.50 | 90.0 | 0.00 |"
