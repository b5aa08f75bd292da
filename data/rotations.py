"""Rotation helpers, written once: projection onto SO(3), angles, the rotation of an axis-angle.

* :func:`project_to_rotation` (numpy) and :func:`project_to_rotation_torch` (batched torch,
  for the voting's box fit on tensors): the proper rotation nearest (Frobenius) to a 3x3
  matrix, by SVD ``M = U S V^T`` -> ``U diag(1, 1, d) V^T`` with ``d = sign det(U V^T)``, so a
  reflection is turned into the nearest rotation (det +1) instead of being returned.
* :func:`rotation_angle` / :func:`rotation_angle_deg`: the angle of the relative rotation
  ``Ra^T Rb``, ``arccos((tr(Ra^T Rb) - 1) / 2)``, in [0, pi].
* :func:`vector_angle_deg`: the angle between two axes (vectors of any length).
* :func:`rodrigues` and :func:`so3_exp`: the rotation about a unit axis (Rodrigues' formula),
  given the angle's cosine and sine, or as the exponential of a rotation vector.
* :func:`plane_basis`: two unit vectors spanning the plane of a normal.

arccos arguments are clipped to [-1, 1], so rounding never turns equal rotations into NaN.
The frame conventions (``rot_x`` ... ``upright_pose``, quaternions) are in
:mod:`data.conventions`; the point-set fit (Umeyama) in :mod:`data.umeyama`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch


def project_to_rotation(M: np.ndarray) -> np.ndarray:
    """The proper rotation (det +1) nearest (Frobenius) to a 3x3 matrix ``M``."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def project_to_rotation_torch(M: torch.Tensor) -> torch.Tensor:
    """:func:`project_to_rotation` of each matrix of a (..., 3, 3) tensor (on its device)."""
    import torch

    U, _, Vh = torch.linalg.svd(M)
    d = torch.sign(torch.linalg.det(U) * torch.linalg.det(Vh))
    d = torch.where(d == 0, torch.ones_like(d), d)
    S = torch.ones(M.shape[:-1], dtype=M.dtype, device=M.device)
    S[..., 2] = d
    return U @ torch.diag_embed(S) @ Vh


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle (radians, in [0, pi]) of the rotation taking ``Ra`` to ``Rb`` (3x3 each)."""
    return math.acos(float(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1.0, 1.0)))


def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """:func:`rotation_angle` in degrees."""
    return math.degrees(rotation_angle(Ra, Rb))


def vector_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (degrees, in [0, 180]) between the vectors ``a`` and ``b`` (3,), of any length."""
    return math.degrees(math.acos(float(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0))))


def skew(v: np.ndarray) -> np.ndarray:
    """The 3x3 matrix ``[v]x`` with ``[v]x @ u = v x u``."""
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def rodrigues(axis: np.ndarray, cos_angle: float, sin_angle: float) -> np.ndarray:
    """Rotation about the unit vector ``axis`` by the angle whose cosine and sine are given
    (Rodrigues: ``I + sin K + (1 - cos) K^2``, ``K = [axis]x``)."""
    K = skew(axis)
    return np.eye(3) + sin_angle * K + (1 - cos_angle) * (K @ K)


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (3,), radians: angle ``|w|`` about ``w / |w|``."""
    w = np.asarray(w, dtype=np.float64)
    a = float(np.linalg.norm(w))
    if a < 1e-12:
        return np.eye(3)
    return rodrigues(w / a, math.cos(a), math.sin(a))


def plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``u``, ``w`` spanning the plane of normal ``n``, ``u x w = n``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, n)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)
