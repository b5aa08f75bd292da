"""Pose errors: known answers, symmetry rules, clipping, batching, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data.conventions import make_sRT, rot_x, rot_y, rot_z
from posenet.metrics import pose_errors, pose_errors_batch
from posenet.metrics.pose_errors import rotation_translation_matrix, symmetric_mask

BOTTLE, BOWL, CAMERA, CAN, LAPTOP, MUG = 1, 2, 3, 4, 5, 6
T0 = np.array([0.05, -0.02, 0.7])


def pose(R, t=T0, s=0.2):
    return make_sRT(R, np.asarray(t, dtype=float), s)


def test_perfect_prediction_has_zero_errors():
    R = Rotation.from_rotvec([0.3, -1.0, 0.4]).as_matrix()
    e = pose_errors(pose(R), pose(R), CAMERA)
    assert e.rot_deg == pytest.approx(0.0, abs=1e-5)
    assert e.trans_cm == 0.0 and e.scale_err == 0.0


def test_rotation_translation_and_scale_known_answers():
    base = Rotation.from_rotvec([0.2, 0.1, -0.3]).as_matrix()
    pred = pose(base @ rot_z(math.radians(30)), T0 + [0.03, 0.04, 0.0], 0.22)
    e = pose_errors(pred, pose(base), LAPTOP)
    assert e.rot_deg == pytest.approx(30.0, abs=1e-9)
    assert e.trans_cm == pytest.approx(5.0, abs=1e-12)
    assert e.scale_err == pytest.approx(0.1, abs=1e-12)
    assert pose_errors(pose(base @ rot_x(math.pi)), pose(base), CAMERA).rot_deg == pytest.approx(180.0, abs=1e-5)


def test_scale_error_uses_metric_extents_when_scales_are_given():
    sc_gt = np.array([0.3, 0.8, 0.3]) / np.linalg.norm([0.3, 0.8, 0.3])
    sc_pred = np.array([0.4, 0.8, 0.3]) / np.linalg.norm([0.4, 0.8, 0.3])
    pred, gt = pose(np.eye(3), s=0.25), pose(np.eye(3), s=0.2)
    e = pose_errors(pred, gt, CAN, scales_pred=sc_pred, scales_gt=sc_gt)
    expected = np.linalg.norm(0.25 * sc_pred - 0.2 * sc_gt) / np.linalg.norm(0.2 * sc_gt)
    assert e.scale_err == pytest.approx(expected, abs=1e-14)
    # Same aspect ratio: reduces to the relative error of the diagonal.
    same = pose_errors(pred, gt, CAN, scales_pred=sc_gt, scales_gt=sc_gt)
    assert same.scale_err == pytest.approx(0.25, abs=1e-14)
    with pytest.raises(ValueError, match="both"):
        pose_errors(pred, gt, CAN, scales_pred=sc_gt)


@pytest.mark.parametrize("cls", [BOTTLE, BOWL, CAN])
def test_symmetric_classes_ignore_rotation_about_y(cls):
    base = Rotation.from_rotvec([0.5, 0.2, 0.1]).as_matrix()
    spun = pose(base @ rot_y(math.radians(77)))
    assert pose_errors(spun, pose(base), cls).rot_deg == pytest.approx(0.0, abs=1e-5)
    tilted = pose(base @ rot_y(1.0) @ rot_x(math.radians(20)))
    assert pose_errors(tilted, pose(base), cls).rot_deg == pytest.approx(20.0, abs=1e-9)
    # The same spin is a full error for an asymmetric class.
    assert pose_errors(spun, pose(base), CAMERA).rot_deg == pytest.approx(77.0, abs=1e-9)


def test_mug_is_symmetric_only_when_its_handle_is_hidden():
    base = Rotation.from_rotvec([0.1, 0.9, 0.1]).as_matrix()
    spun = pose(base @ rot_y(math.radians(40)))
    assert pose_errors(spun, pose(base), MUG, handle_visible=True).rot_deg == pytest.approx(40.0, abs=1e-9)
    assert pose_errors(spun, pose(base), MUG, handle_visible=False).rot_deg == pytest.approx(0.0, abs=1e-5)
    np.testing.assert_array_equal(
        symmetric_mask([1, 2, 3, 4, 5, 6, 6], [1, 1, 0, 1, 0, 1, 0]), [True, True, False, True, False, False, True]
    )


def test_matches_scipy_rotation_angle_and_never_nan():
    n = 500
    R1 = Rotation.random(n, random_state=1).as_matrix()
    R2 = Rotation.random(n, random_state=2).as_matrix()
    A = np.array([pose(r) for r in R1])
    B = np.array([pose(r, T0 + 0.01) for r in R2])
    e = pose_errors_batch(A, B, np.full(n, CAMERA))
    ref = np.degrees(Rotation.from_matrix(np.einsum("nij,nkj->nik", R1, R2)).magnitude())
    np.testing.assert_allclose(e.rot_deg, ref, atol=1e-6)
    np.testing.assert_allclose(e.trans_cm, 100 * np.sqrt(3) * 0.01, atol=1e-12)
    # Nearly identical rotations push NOCS's unclipped arccos argument past 1 (NaN there).
    rng = np.random.default_rng(0)
    noisy = R1 + rng.normal(0, 1e-9, R1.shape)
    C = np.array([pose(r) for r in noisy])
    raw = (np.einsum("nij,nij->n", C[:, :3, :3] / np.cbrt(np.linalg.det(C[:, :3, :3]))[:, None, None], R1) - 1) / 2
    assert np.any(raw > 1.0)
    e = pose_errors_batch(C, A, np.full(n, CAMERA))
    assert np.all(np.isfinite(e.rot_deg)) and np.all(e.rot_deg < 1e-3)


def test_batch_single_and_pairwise_agree():
    rng = np.random.default_rng(4)
    n = 30
    A = np.array([pose(r, T0 + rng.normal(0, 0.02, 3), rng.uniform(0.1, 0.3)) for r in Rotation.random(n, random_state=3).as_matrix()])
    B = np.array([pose(r, T0 + rng.normal(0, 0.02, 3), rng.uniform(0.1, 0.3)) for r in Rotation.random(n, random_state=4).as_matrix()])
    cls = rng.integers(1, 7, n)
    hv = rng.integers(0, 2, n).astype(bool)
    batch = pose_errors_batch(A, B, cls, hv)
    for i in range(n):
        one = pose_errors(A[i], B[i], int(cls[i]), bool(hv[i]))
        assert one.rot_deg == pytest.approx(batch.rot_deg[i], abs=1e-12)
        assert one.trans_cm == pytest.approx(batch.trans_cm[i], abs=1e-12)
        assert one.scale_err == pytest.approx(batch.scale_err[i], abs=1e-12)
    deg, cm = rotation_translation_matrix(A, B, symmetric_mask(cls, hv))
    np.testing.assert_allclose(np.diag(deg), batch.rot_deg, atol=1e-9)
    np.testing.assert_allclose(np.diag(cm), batch.trans_cm, atol=1e-12)
    j = 3  # off-diagonal entries use ground truth j's symmetry
    other = pose_errors(A[0], B[j], int(cls[j]), bool(hv[j]))
    assert deg[0, j] == pytest.approx(other.rot_deg, abs=1e-9)


def test_bad_input_raises_value_error():
    good = pose(np.eye(3))
    with pytest.raises(ValueError, match="sRT_pred.*shape"):
        pose_errors(good[:3], good, CAMERA)
    bad = good.copy()
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="sRT_gt.*non-finite"):
        pose_errors(good, bad, CAMERA)
    shear = good.copy()
    shear[0, 2] = 0.05
    with pytest.raises(ValueError, match="sRT_pred.*scaled rotation"):
        pose_errors(shear, good, CAMERA)
    with pytest.raises(ValueError, match="background"):
        pose_errors(good, good, 0)
    with pytest.raises(ValueError, match="same length"):
        pose_errors_batch(good[None].repeat(2, 0), good[None], [1, 1])
