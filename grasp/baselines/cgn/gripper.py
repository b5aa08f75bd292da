"""Contact-GraspNet's grasp frame and the Panda TCP frame of this package: the one mapping.

CGN's grasp (thesis Eq. 2.4, [SMTF21]) is a contact point ``c``, an approach direction
``a``, a baseline direction ``b`` (unit, orthogonal to ``a``, from ``c`` towards the
opposite finger's contact) and a width ``w``; its pose is the gripper *base* frame

    R = [b, a x b, a],   t = c + (w / 2) b - d a,

x along the baseline, z along the approach, the origin ``d`` = 0.1034 m behind the line
between the two contacts (the Franka hand's base, ``panda_hand``, in ACRONYM's grasps).

The TCP frame (:mod:`grasp.gripper`) has z the approach, y the closing axis and its origin
between the finger pads, :attr:`~grasp.robot.RobotConfig.tcp_offset` (0.1034 m) in front
of ``panda_hand``. So the TCP is CGN's base moved ``d`` along ``a``, i.e. the midpoint
``c + (w / 2) b`` of the two contacts, with y = ``b`` (and x = ``b x a``): a rotation of
-90 deg about z. The gripper is symmetric, so y = ``-b`` (``flip``) is the same grasp with
the fingers swapped, which the arm may reach where the other is beyond joint 7's range.
"""

from __future__ import annotations

import numpy as np

CGN_GRIPPER_DEPTH = 0.1034
"""m: from CGN's grasp (base) frame to its contact line along the approach (its ``gripper_depth``)."""


def cgn_grasp_pose(contact: np.ndarray, approach: np.ndarray, baseline: np.ndarray, width: np.ndarray,
                   depth: float = CGN_GRIPPER_DEPTH) -> np.ndarray:
    """CGN's grasp poses ``(..., 4, 4)`` (Eq. 2.4) from contacts ``(..., 3)`` (m), unit
    approach and baseline directions ``(..., 3)`` and widths ``(...)`` (m), in their frame."""
    c, a, b = (np.asarray(v, dtype=np.float64) for v in (contact, approach, baseline))
    w = np.asarray(width, dtype=np.float64)[..., None]
    T = np.zeros(c.shape[:-1] + (4, 4))
    T[..., :3, 0] = b
    T[..., :3, 1] = np.cross(a, b)
    T[..., :3, 2] = a
    T[..., :3, 3] = c + 0.5 * w * b - depth * a
    T[..., 3, 3] = 1.0
    return T


def tcp_from_cgn(T_cgn: np.ndarray, depth: float = CGN_GRIPPER_DEPTH, flip: bool = False) -> np.ndarray:
    """The Panda TCP pose ``(..., 4, 4)`` of CGN grasp poses ``T_cgn`` ``(..., 4, 4)`` (same frame).

    Origin: CGN's origin plus ``depth`` (m) along its z (the approach), the contacts'
    midpoint; axes: z = CGN's z (approach), y = CGN's x (baseline), x = y x z. With
    ``flip``, y = -baseline (x again y x z): the same pose turned 180 deg about its z.
    """
    T = np.asarray(T_cgn, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"tcp_from_cgn: expected (..., 4, 4) poses, got shape {T.shape}")
    b, a = T[..., :3, 0], T[..., :3, 2]
    y = -b if flip else b
    out = np.zeros_like(T)
    out[..., :3, 0] = np.cross(y, a)
    out[..., :3, 1] = y
    out[..., :3, 2] = a
    out[..., :3, 3] = T[..., :3, 3] + depth * a
    out[..., 3, 3] = 1.0
    return out
