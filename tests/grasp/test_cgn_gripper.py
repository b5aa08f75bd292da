"""Contact-GraspNet's grasp frame (thesis Eq. 2.4) mapped to the Panda TCP frame of grasp.gripper."""

from __future__ import annotations

import numpy as np
import pytest

from grasp.baselines.cgn.gripper import CGN_GRIPPER_DEPTH, cgn_grasp_pose, tcp_from_cgn
from grasp.gripper import PANDA_GRIPPER
from grasp.robot import RobotConfig


def test_a_top_down_cgn_grasp_maps_to_the_expected_tcp_pose():
    # contact on the -x side of a 6 cm object at z = 5 cm, fingers closing along +x, approach from above
    c, a, b, w = np.array([0.10, 0.20, 0.05]), np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]), 0.06
    T_cgn = cgn_grasp_pose(c, a, b, w)
    assert np.allclose(T_cgn[:3, :3], np.column_stack([b, np.cross(a, b), a]))
    assert np.allclose(T_cgn[:3, 3], [0.13, 0.20, 0.05 + 0.1034])  # Eq. 2.4: c + w/2 b - d a
    T = tcp_from_cgn(T_cgn)
    assert np.allclose(T[:3, 3], [0.13, 0.20, 0.05])  # the contacts' midpoint
    assert np.allclose(T[:3, 2], a)  # approach: the TCP's z
    assert np.allclose(T[:3, 1], b)  # fingers close along the baseline: the TCP's y
    assert np.allclose(T[:3, 0], [0.0, 1.0, 0.0])  # x = y cross z
    assert np.isclose(np.linalg.det(T[:3, :3]), 1.0) and np.allclose(T[3], [0, 0, 0, 1])
    flipped = tcp_from_cgn(T_cgn, flip=True)
    assert np.allclose(flipped[:3, 3], T[:3, 3]) and np.allclose(flipped[:3, 1], -b) and np.allclose(flipped[:3, 2], a)
    assert np.isclose(np.linalg.det(flipped[:3, :3]), 1.0)


def test_both_contacts_sit_on_the_finger_pads_at_the_tcp_depth():
    rng = np.random.default_rng(0)
    n = 200
    a = rng.normal(size=(n, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = rng.normal(size=(n, 3))
    b -= (b * a).sum(1, keepdims=True) * a
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    c = rng.uniform(-0.3, 0.3, (n, 3))
    w = rng.uniform(0.0, 0.08, n)
    T = tcp_from_cgn(cgn_grasp_pose(c, a, b, w))
    assert T.shape == (n, 4, 4)
    assert np.allclose(np.einsum("nij,nkj->nik", T[:, :3, :3], T[:, :3, :3]), np.eye(3), atol=1e-12)
    for contact, sign in ((c, -1.0), (c + w[:, None] * b, 1.0)):
        local = np.einsum("nji,nj->ni", T[:, :3, :3], contact - T[:, :3, 3])  # in each TCP frame
        assert np.allclose(local[:, 0], 0.0, atol=1e-12) and np.allclose(local[:, 2], 0.0, atol=1e-12)
        assert np.allclose(local[:, 1], sign * w / 2)  # along the closing axis, w/2 either side
        assert PANDA_GRIPPER.pad_region(opening=0.08).contains(local).all()
    # the hand (panda_hand) is CGN's grasp frame: the TCP offset behind the TCP along the approach
    T_cgn = cgn_grasp_pose(c, a, b, w)
    hand = T[:, :3, 3] - RobotConfig().tcp_offset * T[:, :3, 2]
    assert np.allclose(hand, T_cgn[:, :3, 3])
    assert RobotConfig().tcp_offset == CGN_GRIPPER_DEPTH


def test_tcp_from_cgn_rejects_what_is_not_a_pose():
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 4\)"):
        tcp_from_cgn(np.eye(3))
