"""data.rotations: SO(3) projection (numpy and torch), rotation angles, axis angles, Rodrigues."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from data.conventions import rot_x, rot_y, rot_z
from data.rotations import (
    project_to_rotation,
    project_to_rotation_torch,
    rodrigues,
    rotation_angle,
    rotation_angle_deg,
    skew,
    so3_exp,
    vector_angle_deg,
)


def nearest_rotation_by_search(M: np.ndarray, rng: np.random.Generator, n: int = 20000) -> float:
    """Smallest Frobenius distance from ``M`` to ``n`` random rotations near the answer."""
    return min(np.linalg.norm(M - R) for R in Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix())


@pytest.mark.parametrize("seed", range(5))
def test_projection_of_a_noisy_rotation_is_the_nearest_proper_rotation(seed):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    M = R + rng.normal(0, 0.03, (3, 3))
    P = project_to_rotation(M)
    np.testing.assert_allclose(P @ P.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(P) == pytest.approx(1.0, abs=1e-12)
    # the nearest: no rotation close to it is nearer to M
    d = np.linalg.norm(M - P)
    near = [so3_exp(rng.normal(0, 0.02, 3)) @ P for _ in range(2000)]
    assert d <= min(np.linalg.norm(M - Q) for Q in near) + 1e-12
    assert d <= nearest_rotation_by_search(M, rng)
    assert rotation_angle_deg(P, R) < 10.0  # and close to the rotation the noise was added to


def test_projection_of_an_exact_rotation_returns_it():
    R = Rotation.random(random_state=3).as_matrix()
    np.testing.assert_allclose(project_to_rotation(R), R, atol=1e-12)
    np.testing.assert_allclose(project_to_rotation(2.5 * R), R, atol=1e-12)  # scale does not matter


def test_projection_of_a_reflection_is_a_proper_rotation():
    R = Rotation.random(random_state=7).as_matrix()
    F = R @ np.diag([1.0, 1.0, -1.0])  # det -1: the nearest orthogonal matrix is F itself
    assert np.linalg.det(F) == pytest.approx(-1.0)
    P = project_to_rotation(F)
    assert np.linalg.det(P) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(P @ P.T, np.eye(3), atol=1e-12)
    # a reflection through a plane is at Frobenius distance 2 from the nearest rotation
    assert np.linalg.norm(F - P) == pytest.approx(2.0, abs=1e-9)
    rng = np.random.default_rng(0)
    assert np.linalg.norm(F - P) <= nearest_rotation_by_search(F, rng)
    # -I (a point reflection) is at distance 2 from a half turn, its nearest rotation
    Q = project_to_rotation(-np.eye(3))
    assert np.linalg.det(Q) == pytest.approx(1.0) and np.linalg.norm(-np.eye(3) - Q) == pytest.approx(2.0)


def test_torch_projection_matches_numpy_batched_and_fixes_reflections():
    rng = np.random.default_rng(1)
    Ms = rng.normal(size=(6, 3, 3))
    Ms[0] = -np.eye(3)
    Ms[1] = Rotation.random(random_state=2).as_matrix() @ np.diag([1.0, -1.0, 1.0])
    P = project_to_rotation_torch(torch.from_numpy(Ms))
    assert P.shape == (6, 3, 3) and P.dtype == torch.float64
    np.testing.assert_allclose(torch.linalg.det(P).numpy(), 1.0, atol=1e-12)
    for M, Pt in zip(Ms, P.numpy(), strict=True):
        np.testing.assert_allclose(Pt, project_to_rotation(M), atol=1e-12)
    nested = project_to_rotation_torch(torch.from_numpy(Ms).reshape(2, 3, 3, 3))  # any leading shape
    np.testing.assert_allclose(nested.reshape(6, 3, 3).numpy(), P.numpy(), atol=0)


@pytest.mark.parametrize("make, angle", [(rot_x, 0.3), (rot_y, 1.2), (rot_z, -2.0), (rot_x, math.pi)])
def test_angle_between_known_rotations(make, angle):
    base = Rotation.random(random_state=11).as_matrix()
    assert rotation_angle(base, base @ make(angle)) == pytest.approx(abs(angle), abs=1e-7)
    assert rotation_angle(base, make(angle) @ base) == pytest.approx(abs(angle), abs=1e-7)
    assert rotation_angle_deg(base @ make(angle), base) == pytest.approx(math.degrees(abs(angle)), abs=1e-5)


def test_rotation_angle_of_equal_rotations_is_zero_not_nan():
    R = Rotation.random(random_state=5).as_matrix()
    assert rotation_angle(R, R) == pytest.approx(0.0, abs=1e-6)
    assert rotation_angle(np.eye(3), rot_z(math.radians(90))) == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("a, b, deg", [
    ([1, 0, 0], [0, 1, 0], 90.0),
    ([0, 0, 1], [0, 0, 3], 0.0),          # lengths do not matter
    ([0, 0, 1], [0, 0, -0.5], 180.0),
    ([1, 1, 0], [1, 0, 0], 45.0),
    ([1, 1, 1], [1, 0, 0], math.degrees(math.acos(1 / math.sqrt(3)))),
])
def test_angle_between_known_axes(a, b, deg):
    assert vector_angle_deg(np.array(a, float), np.array(b, float)) == pytest.approx(deg, abs=1e-6)


def test_rodrigues_and_so3_exp_agree_with_known_rotations():
    for make, axis in ((rot_x, [1.0, 0, 0]), (rot_y, [0, 1.0, 0]), (rot_z, [0, 0, 1.0])):
        for angle in (0.0, 0.4, -1.3, math.pi):
            axis_ = np.array(axis)
            np.testing.assert_allclose(rodrigues(axis_, math.cos(angle), math.sin(angle)), make(angle), atol=1e-12)
            np.testing.assert_allclose(so3_exp(angle * axis_), make(angle), atol=1e-12)
    w = np.array([0.3, -0.2, 0.9])
    np.testing.assert_allclose(so3_exp(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(so3_exp(np.zeros(3)), np.eye(3))
    assert rotation_angle(np.eye(3), so3_exp(w)) == pytest.approx(np.linalg.norm(w))
    v, u = np.array([1.0, 2.0, 3.0]), np.array([-0.5, 0.1, 0.7])
    np.testing.assert_allclose(skew(v) @ u, np.cross(v, u))
