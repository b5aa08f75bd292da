"""Mugs that a view from above shows and the network missed, recovered from their rims.

Seen from above, a mug is mostly its inside: a floor a centimetre above the table, walled in
by the ring of dropped depth round its rim (:mod:`posenet.rim_ring`). The network, at
160x120, calls many such insides background, and the mug is missing from the twin.
:func:`recover_top_down_mugs` runs after :func:`posenet.tabletop.refine_on_pixels` in
:class:`posenet.Predictor` and adds them. Positions are in the camera frame (OpenCV), metres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from data.conventions import MUG_CLASS_ID
from posenet.free_space import free_space_handle
from posenet.metrics.iou3d import box_corners_batch
from posenet.rim_ring import fit_rim_ring, floor_seeds, looks_down, rim_axis, ring_height
from posenet.tabletop import Body, TabletopPrior, body_of, inside_any_box, turned_to_handle, turned_toward
from posenet.voting import VotedInstance


def upright_frame(axis: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(3, 3) rotation with y the table normal ``n`` and x pointing away from the camera, in
    the table plane, through ``axis`` (a hidden handle's direction)."""
    x = axis - (axis @ n) * n
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(n, [1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    return np.stack([x, n, np.cross(x, n)], axis=1)


def recover_top_down_mugs(instances: Sequence[VotedInstance], labels: np.ndarray, points: np.ndarray,
                          depth: np.ndarray, K: np.ndarray,
                          prior: TabletopPrior) -> tuple[list[VotedInstance], np.ndarray, list[int | None]]:
    """The detections of a view that looks down on the table, with the mugs that the rings of
    dropped depth show and no detection holds; returns ``(instances, labels, origins)``:
    ``origins[k]`` is the index in ``instances`` of output ``k``, None for a recovered mug.

    ``instances`` are :class:`~posenet.voting.VotedInstance` after
    :func:`posenet.tabletop.refine_on_pixels`; ``labels`` (H, W) the pixel labels (``k + 1``
    for ``instances[k]``, 0 none) and ``points`` (H, W, 3) the back-projected pixels
    (:func:`posenet.pixels.propagate_labels`); ``depth`` (H, W) metres, 0 invalid, ``K`` its
    intrinsics. For each floor (:func:`floor_seeds`) whose ring fits (:func:`fit_rim_ring`,
    ``ring_min_coverage``) with a rim radius in ``ring_radius_range_m``:

    - a detection whose axis lies within ``ring_same_fraction`` rim radii of the ring's
      holds the mug already (so does a mug recovered within one radius): nothing changes;
    - detections whose axes lie inside the rim are pieces of it (or of a merge): they go,
      and the mug takes the highest of their scores;
    - otherwise the mug is added with score ``ring_score``.

    A mug's handle is looked for among the pixels round it that no remaining detection
    holds (:func:`posenet.tabletop.turned_to_handle`), then in the free space round it
    (:func:`posenet.free_space.free_space_handle`); with neither it points away from the
    camera. It gets the pixels inside its box (grown by ``handle_margin``) that no other
    detection holds. Without a table plane, or for a camera further than
    ``ring_max_tilt_deg`` from the table normal, the inputs are returned as they are.
    """
    unchanged = list(instances), labels, list(range(len(instances)))
    tables = [inst.table for inst in instances if inst.table is not None]
    if not prior.ring_recover or not tables:
        return unchanged
    n, d = np.asarray(tables[0][:3], dtype=np.float64), float(tables[0][3])
    if not looks_down(n, prior.ring_max_tilt_deg):
        return unchanged
    K = np.asarray(K, dtype=np.float64)
    depth = np.asarray(depth, dtype=np.float64)
    valid = depth > 0
    heights = np.where(valid, points @ n + d, np.inf)
    kept = [(inst, k + 1) for k, inst in enumerate(instances)]  # (instance, its label in ``labels``)
    added: list[tuple[VotedInstance, int]] = []
    labels = labels.copy()
    next_label = len(instances) + 1
    dense = replace(prior, handle_min_points=prior.dense_handle_min_points)
    for centre, radius in floor_seeds(depth, heights, K, prior):
        ring = fit_rim_ring(depth, centre, 1.15 * radius)
        if ring is None or ring.coverage < prior.ring_min_coverage:
            continue
        h = ring_height(ring, heights, depth, prior)
        axis, rim_radius = rim_axis(ring, h, K, n, d)
        R = rim_radius * prior.ring_radius_gain
        if not prior.ring_radius_range_m[0] <= R <= prior.ring_radius_range_m[1]:
            continue
        offsets = [_axis_offset(inst, axis, n) for inst, _ in kept]
        if any(o < prior.ring_same_fraction * R for o in offsets) or any(
                _axis_offset(inst, axis, n) < R for inst, _ in added):
            continue
        pieces = [i for i, o in enumerate(offsets) if o < R]
        score = max((kept[i][0].score for i in pieces), default=prior.ring_score)
        piece_labels = [kept[i][1] for i in pieces]
        kept = [item for i, item in enumerate(kept) if i not in pieces]
        others = [inst for inst, _ in kept + added]
        free_pixels = valid & ((labels == 0) | np.isin(labels, piece_labels))
        body = Body(axis=axis, radius=R, reach=prior.ring_reach_m, R=upright_frame(axis, n), height=h,
                    class_id=MUG_CLASS_ID)
        near = points[free_pixels]
        rel = near - axis
        up = rel @ n
        radial = np.linalg.norm(rel - up[:, None] * n, axis=1)
        reach = R + prior.reach_factor * prior.ring_reach_m + prior.beyond_m + 4 * prior.handle_margin
        near = near[(radial < reach) & (up > 0)]
        near = near[~inside_any_box(near, others, -prior.handle_margin)]
        body, found = turned_to_handle(body, near, np.zeros((0, 3)), dense)
        if not found:
            direction = free_space_handle(body, depth, K, prior)
            if direction is not None:
                body = turned_toward(body, direction)
        sRT, scales = body.box()
        mug = VotedInstance(class_id=MUG_CLASS_ID, score=float(score), sRT=sRT, scales=scales,
                            point_indices=np.zeros(0, dtype=np.int64), corners=box_corners_batch(sRT[None], scales[None])[0],
                            centre_vote=sRT[:3, 3].copy(), table=np.array([*n, d]))
        labels[np.isin(labels, piece_labels)] = 0
        mine = free_pixels & (labels == 0)
        mine[mine] = inside_any_box(points[mine], [mug], prior.handle_margin)
        labels[mine] = next_label
        added.append((mug, next_label))
        next_label += 1
    if len(kept) == len(instances) and not added:
        return unchanged
    final = kept + added
    relabel = np.zeros(next_label, dtype=labels.dtype)
    for k, (_, label) in enumerate(final):
        relabel[label] = k + 1
    origins = [label - 1 if label <= len(instances) else None for _, label in final]
    return [inst for inst, _ in final], relabel[labels], origins


def _axis_offset(inst, axis: np.ndarray, n: np.ndarray) -> float:
    """Distance (m), in the table plane, from ``axis`` to the axis of an upright detection
    (``inf`` for one the prior did not set on the table)."""
    if inst.table is None:
        return math.inf
    e = body_of(inst.sRT, inst.scales, inst.class_id).axis - axis
    return float(np.linalg.norm(e - (e @ n) * n))

