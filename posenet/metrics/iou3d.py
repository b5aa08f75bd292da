"""3D IoU of two NOCS boxes: exact, NOCS-compatible (bug included) and axis-aligned.

A box is given the NOCS way: ``sRT`` (4x4, ``[[s R, t], [0, 1]]``, camera frame, metres) and
``scales`` (3,), the extents in the normalised canonical frame; its corners are
``sRT @ (NOCS_CORNER_SIGNS * scales / 2)`` (see :mod:`data.conventions`), so the metric extents
are ``s * scales``.

Modes
-----
``"exact"``
    Volume of the true intersection of the two oriented boxes, in float64. Each box's six faces
    are clipped against the other box's six planes (Sutherland-Hodgman, vectorised over all
    pairs); the clipped faces bound the intersection polytope, whose volume follows from the
    divergence theorem, ``V = 1/3 sum_f c_f area_f`` (``c_f`` the face plane's offset). The pair
    is centred on the midpoint of the two box centres first, so large camera coordinates cost
    no precision. Degenerate cases are handled explicitly rather than by luck: a face coplanar
    with a face of the other box and facing the same way is counted once (identical boxes,
    flush faces); faces touching from opposite sides cancel (touching boxes give 0); a box of
    zero volume gives 0.
``"nocs"``
    A literal re-implementation of NOCS's ``compute_3d_iou_new`` (hughw19/NOCS_CVPR2019,
    ``utils.py``), kept for comparison with published tables. NOCS holds the corners as a
    ``[3, 8]`` array and reduces it with ``amax/amin(axis=0)``, i.e. over x, y, z of each
    corner instead of over the corners; the 8 resulting "extents" are multiplied as if they
    were a volume. The thesis (section 3.3.4, Figure 3.7b) shows the result can be large for
    boxes that do not overlap at all. The only deviation from NOCS: a zero "union" returns 0
    where NOCS divides by zero.
``"aabb"``
    What NOCS meant: the IoU of the camera-frame axis-aligned hulls of the two boxes' corners.
    An upper-bound-like approximation that depends on the camera orientation.

Symmetry
--------
With ``symmetric=True`` (bottle, bowl, can; a mug whose handle is not visible) every mode
takes, as NOCS does, the maximum over box 1 rotated about its own y axis,
``sRT_1 @ Ry(2 pi i / 20)`` for ``i = 0 .. 19`` (for the exact and aabb modes, ``i`` and
``i + 10`` give the same box, so only 10 are evaluated). The maximum over this 18-degree grid is a
lower bound of the maximum over all angles; keeping NOCS's grid for the exact and aabb modes
too makes the three modes differ only in how one pair of boxes is measured. In NOCS's
evaluation box 1 is the prediction and box 2 the ground truth.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from data.conventions import NOCS_CORNER_SIGNS
from posenet.metrics.checks import check_batch_lengths, check_scales, check_similarity

IouMode = Literal["exact", "nocs", "aabb"]
IOU_MODES: tuple[str, ...] = ("exact", "nocs", "aabb")

SYMMETRY_STEPS = 20
"""Rotations of box 1 about its y axis tried for symmetric objects (NOCS: 20)."""

COPLANAR_REL_TOL = 1e-12
"""Distance below which a point counts as lying on a plane, relative to the largest centred
corner coordinate of the pair. Rounding in the plane tests is ~1e-16 of that scale, so this
only decides genuinely coplanar faces; the volume error it can introduce is of the same
relative size."""

_CHUNK = 512  # pairs per vectorised pass: arrays stay in cache, memory stays bounded


def iou_3d(
    sRT_1: np.ndarray,
    scales_1: np.ndarray,
    sRT_2: np.ndarray,
    scales_2: np.ndarray,
    *,
    mode: IouMode,
    symmetric: bool = False,
) -> float:
    """3D IoU in [0, 1] of box 1 ``(sRT_1 (4, 4), scales_1 (3,))`` and box 2, by ``mode``.

    See the module docstring for the modes and the symmetric maximum. ``ValueError`` for a
    wrong shape, a non-finite value, a negative extent or an ``sRT`` that is not a proper
    similarity (shear, non-uniform scale, reflection).
    """
    sRT_1 = check_similarity(sRT_1, "sRT_1", batched=False)
    sRT_2 = check_similarity(sRT_2, "sRT_2", batched=False)
    scales_1 = check_scales(scales_1, "scales_1", batched=False)
    scales_2 = check_scales(scales_2, "scales_2", batched=False)
    out = _iou_batch_checked(
        sRT_1[None], scales_1[None], sRT_2[None], scales_2[None], mode, np.array([bool(symmetric)])
    )
    return float(out[0])


def iou_3d_batch(
    sRT_1: np.ndarray,
    scales_1: np.ndarray,
    sRT_2: np.ndarray,
    scales_2: np.ndarray,
    *,
    mode: IouMode,
    symmetric: bool | np.ndarray = False,
) -> np.ndarray:
    """IoU (N,) of N box pairs: ``sRT_* (N, 4, 4)``, ``scales_* (N, 3)``; ``symmetric`` bool or (N,)."""
    sRT_1 = check_similarity(sRT_1, "sRT_1", batched=True)
    sRT_2 = check_similarity(sRT_2, "sRT_2", batched=True)
    scales_1 = check_scales(scales_1, "scales_1", batched=True)
    scales_2 = check_scales(scales_2, "scales_2", batched=True)
    n = check_batch_lengths(sRT_1=sRT_1, scales_1=scales_1, sRT_2=sRT_2, scales_2=scales_2)
    sym = np.asarray(symmetric)
    if sym.ndim == 0:
        sym = np.full(n, bool(sym))
    elif sym.shape != (n,):
        raise ValueError(f"`symmetric` must be a bool or have shape ({n},), got {sym.shape}")
    return _iou_batch_checked(sRT_1, scales_1, sRT_2, scales_2, mode, sym.astype(bool))


def symmetry_rotations(steps: int = SYMMETRY_STEPS) -> np.ndarray:
    """(steps, 4, 4) homogeneous rotations about y by ``2 pi i / steps``, i = 0 .. steps-1."""
    out = np.zeros((steps, 4, 4))
    for i in range(steps):
        a = 2.0 * math.pi * i / float(steps)
        c, s = math.cos(a), math.sin(a)
        out[i] = [[c, 0.0, s, 0.0], [0.0, 1.0, 0.0, 0.0], [-s, 0.0, c, 0.0], [0.0, 0.0, 0.0, 1.0]]
    return out


def box_corners_batch(sRT: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """(N, 8, 3) camera-frame corners, NOCS order, of boxes ``sRT (N, 4, 4)``, ``scales (N, 3)``."""
    local = NOCS_CORNER_SIGNS[None] * (scales[:, None, :] / 2.0)
    return local @ np.swapaxes(sRT[:, :3, :3], 1, 2) + sRT[:, None, :3, 3]


# --------------------------------------------------------------------------- dispatch


def _iou_batch_checked(sRT_1, scales_1, sRT_2, scales_2, mode: str, sym: np.ndarray) -> np.ndarray:
    if mode not in IOU_MODES:
        raise ValueError(f"`mode` must be one of {IOU_MODES}, got {mode!r}")
    fn = {"exact": _iou_exact, "nocs": _iou_nocs, "aabb": _iou_aabb}[mode]
    out = np.zeros(len(sRT_1))
    plain = ~sym
    if np.any(plain):
        out[plain] = fn(sRT_1[plain], scales_1[plain], sRT_2[plain], scales_2[plain])
    if np.any(sym):
        idx = np.flatnonzero(sym)
        rots = symmetry_rotations()
        if mode != "nocs":
            # A box is unchanged as a set by a half turn about its own y axis, so rotations i
            # and i + 10 of the 20 give the same box: the set-based modes need only the first
            # half. NOCS's formula pairs corners by index, so it gets all 20.
            rots = rots[: SYMMETRY_STEPS // 2]
        k = len(rots)
        rotated = (sRT_1[idx][:, None] @ rots[None]).reshape(-1, 4, 4)
        vals = fn(
            rotated,
            np.repeat(scales_1[idx], k, axis=0),
            np.repeat(sRT_2[idx], k, axis=0),
            np.repeat(scales_2[idx], k, axis=0),
        )
        out[idx] = vals.reshape(-1, k).max(axis=1)
    return out


# --------------------------------------------------------------------------- NOCS and AABB


def _iou_nocs(sRT_1, scales_1, sRT_2, scales_2) -> np.ndarray:
    # NOCS's [3, 8] corner array reduced over axis 0 = over the xyz coordinates of each corner.
    c1 = box_corners_batch(sRT_1, scales_1)
    c2 = box_corners_batch(sRT_2, scales_2)
    max1, min1 = c1.max(axis=2), c1.min(axis=2)  # (N, 8)
    max2, min2 = c2.max(axis=2), c2.min(axis=2)
    overlap = np.minimum(max1, max2) - np.maximum(min1, min2)
    inter = np.where(overlap.min(axis=1) < 0, 0.0, np.prod(overlap, axis=1))
    union = np.prod(max1 - min1, axis=1) + np.prod(max2 - min2, axis=1) - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def _iou_aabb(sRT_1, scales_1, sRT_2, scales_2) -> np.ndarray:
    c1 = box_corners_batch(sRT_1, scales_1)
    c2 = box_corners_batch(sRT_2, scales_2)
    max1, min1 = c1.max(axis=1), c1.min(axis=1)  # (N, 3)
    max2, min2 = c2.max(axis=1), c2.min(axis=1)
    inter = np.prod(np.clip(np.minimum(max1, max2) - np.maximum(min1, min2), 0.0, None), axis=1)
    union = np.prod(max1 - min1, axis=1) + np.prod(max2 - min2, axis=1) - inter
    return np.clip(np.divide(inter, union, out=np.zeros_like(inter), where=union > 0), 0.0, 1.0)


# --------------------------------------------------------------------------- exact


def _face_table() -> np.ndarray:
    """(6, 4) corner indices of the faces +x, -x, +y, -y, +z, -z, counter-clockwise seen from
    outside, so each face's vector area points along its outward normal."""
    faces = []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3  # e_b x e_c = e_a
        for sign in (1.0, -1.0):
            idx = np.flatnonzero(NOCS_CORNER_SIGNS[:, a] == sign)
            pts = NOCS_CORNER_SIGNS[idx]
            order = idx[np.argsort(np.arctan2(pts[:, c], pts[:, b]))]
            faces.append(order if sign > 0 else order[::-1])
    return np.array(faces)


_FACES = _face_table()


def _box_planes(corners: np.ndarray, sR: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals (N, 6, 3) and offsets (N, 6) of the faces in :data:`_FACES` order.

    Normals come from cross products of the columns of ``sR`` (not of the scaled edges), so
    they stay defined for a box that is flat along one axis.
    """
    cols = np.moveaxis(sR, 2, 1)  # (N, 3 axes, 3)
    n = np.stack(
        [np.cross(cols[:, 1], cols[:, 2]), np.cross(cols[:, 2], cols[:, 0]), np.cross(cols[:, 0], cols[:, 1])],
        axis=1,
    )
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    normals = np.repeat(n, 2, axis=1) * np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])[None, :, None]
    centres = corners[:, _FACES].mean(axis=2)  # (N, 6, 3)
    offsets = np.einsum("nfj,nfj->nf", normals, centres)
    return normals, offsets


def _clip_polygons(poly, normal, offset, eps):
    """Clip polygons (R, k, 3) by the half-spaces ``normal . x <= offset + eps`` (one per row).

    Returns the clipped polygons (R', k', 3) and the indices (R',) of the input rows that kept
    a non-empty part. Output rows have a common length; a shorter polygon is padded by
    repeating its last vertex, which adds zero-length edges and leaves its vector area
    unchanged.
    """
    d = np.einsum("rkj,rj->rk", poly, normal) - offset[:, None]
    inside = d <= eps[:, None]
    n_in = inside.sum(axis=1)
    m, k = inside.shape
    whole = np.flatnonzero(n_in == k)  # untouched by this plane
    part = np.flatnonzero((n_in > 0) & (n_in < k))
    if len(part) == 0:
        return poly[whole], whole
    p, dp, ins = poly[part], d[part], inside[part]
    nxt = np.roll(p, -1, axis=1)
    d_nxt = np.roll(dp, -1, axis=1)
    crossing = ins != np.roll(ins, -1, axis=1)
    denom = np.where(crossing, dp - d_nxt, 1.0)
    t = np.clip(dp / denom, 0.0, 1.0)  # clamped: a vertex within eps of the plane stays put
    cut = p + t[..., None] * (nxt - p)
    cand = np.stack([p, cut], axis=2).reshape(len(part), 2 * k, 3)
    keep = np.stack([ins, crossing], axis=2).reshape(len(part), 2 * k)
    count = keep.sum(axis=1)
    width = max(int(count.max()), k)
    # Scatter the kept entries (inside vertices and crossings, in boundary order) to the front,
    # then pad every row with its own last vertex.
    pos = np.cumsum(keep, axis=1) - 1
    out = np.empty((len(part), width, 3))
    r, c = np.nonzero(keep)
    out[r, pos[r, c]] = cand[r, c]
    slot = np.minimum(np.arange(width)[None, :], count[:, None] - 1)
    out = np.take_along_axis(out, slot[..., None], axis=1)
    kept = poly[whole]
    if width > k:
        kept = np.concatenate([kept, np.repeat(kept[:, -1:], width - k, axis=1)], axis=1)
    return np.concatenate([kept, out]), np.concatenate([whole, part])


def _intersection_volume(c1, sR1, c2, sR2, scale) -> np.ndarray:
    """Volume (N,) of the intersection of boxes with corners c1, c2 (N, 8, 3), centred."""
    n_pairs = len(c1)
    eps = COPLANAR_REL_TOL * scale
    n1, o1 = _box_planes(c1, sR1)
    n2, o2 = _box_planes(c2, sR2)

    # A face of box 2 lying in a face plane of box 1 with the same outward normal bounds the
    # same region as that face of box 1: count it once (identical boxes, flush faces).
    d2_in_1 = np.einsum("nfj,nkj->nfk", n1, c2) - o1[:, :, None]  # (N, 6 planes of 1, 8 corners of 2)
    on_plane = np.abs(d2_in_1[:, :, _FACES]).max(axis=3) <= eps[:, None, None]  # (N, 6 of 1, 6 of 2)
    same_side = np.einsum("nfj,ngj->nfg", n1, n2) > 0
    duplicate_2 = np.any(on_plane & same_side, axis=1)  # (N, 6)

    # Rows: the 6 faces of box 1 (clipped by box 2's planes), then the 6 faces of box 2.
    polys = np.concatenate([c1[:, _FACES], c2[:, _FACES]], axis=1).reshape(-1, 4, 3)
    own_n = np.concatenate([n1, n2], axis=1).reshape(-1, 3)
    own_o = np.concatenate([o1, o2], axis=1).reshape(-1)
    clip_n = np.concatenate([np.repeat(n2[:, None], 6, 1), np.repeat(n1[:, None], 6, 1)], axis=1).reshape(-1, 6, 3)
    clip_o = np.concatenate([np.repeat(o2[:, None], 6, 1), np.repeat(o1[:, None], 6, 1)], axis=1).reshape(-1, 6)
    pair = np.repeat(np.arange(n_pairs), 12)
    active = np.flatnonzero(~np.concatenate([np.zeros((n_pairs, 6), bool), duplicate_2], axis=1).reshape(-1))

    poly = polys[active]
    for j in range(6):
        poly, kept = _clip_polygons(poly, clip_n[active, j], clip_o[active, j], eps[pair[active]])
        active = active[kept]
        if len(active) == 0:
            return np.zeros(n_pairs)
    rel = poly - poly[:, :1]
    vec_area = 0.5 * np.cross(rel, np.roll(rel, -1, axis=1)).sum(axis=1)  # (R, 3)
    contrib = own_o[active] * np.einsum("rj,rj->r", vec_area, own_n[active]) / 3.0
    return np.bincount(pair[active], weights=contrib, minlength=n_pairs)


def _iou_exact(sRT_1, scales_1, sRT_2, scales_2) -> np.ndarray:
    n = len(sRT_1)
    out = np.zeros(n)
    vol1 = np.linalg.det(sRT_1[:, :3, :3]) * np.prod(scales_1, axis=1)
    vol2 = np.linalg.det(sRT_2[:, :3, :3]) * np.prod(scales_2, axis=1)
    # Centre each pair on the midpoint of its box centres before building corners, so the
    # clipping works with coordinates of the size of the boxes, not of the camera distance.
    half = 0.5 * (sRT_1[:, :3, 3] - sRT_2[:, :3, 3])
    local1 = (NOCS_CORNER_SIGNS[None] * (scales_1[:, None] / 2)) @ np.swapaxes(sRT_1[:, :3, :3], 1, 2)
    local2 = (NOCS_CORNER_SIGNS[None] * (scales_2[:, None] / 2)) @ np.swapaxes(sRT_2[:, :3, :3], 1, 2)
    c1 = local1 + half[:, None]
    c2 = local2 - half[:, None]
    scale = np.maximum(np.abs(c1).max(axis=(1, 2)), np.abs(c2).max(axis=(1, 2)))
    eps = COPLANAR_REL_TOL * scale
    # Only pairs of non-degenerate boxes whose axis-aligned hulls overlap need clipping.
    hull_gap = np.maximum(c1.min(axis=1) - c2.max(axis=1), c2.min(axis=1) - c1.max(axis=1)).max(axis=1)
    todo = np.flatnonzero((vol1 > 0) & (vol2 > 0) & (hull_gap <= eps))
    for start in range(0, len(todo), _CHUNK):
        idx = todo[start : start + _CHUNK]
        inter = _intersection_volume(c1[idx], sRT_1[idx, :3, :3], c2[idx], sRT_2[idx, :3, :3], scale[idx])
        inter = np.clip(inter, 0.0, np.minimum(vol1[idx], vol2[idx]))
        out[idx] = np.clip(inter / (vol1[idx] + vol2[idx] - inter), 0.0, 1.0)
    return out
