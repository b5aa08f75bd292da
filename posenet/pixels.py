"""Pixels of detections: every valid depth pixel takes the detection of its nearest sampled
point (3D), so that a detection's points are the full image's and not only the network's
sample (see :class:`posenet.Predictor`, which does this at the original resolution, and
:class:`posenet.module.PoseModule`, which does it on the network's resized ``xyz_map``).
Positions are in the camera frame (OpenCV), metres.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from data.conventions import backproject
from data.sampling import InputConfig

MIN_DENSE_RADIUS = 0.005
MAX_DENSE_RADIUS = 0.05


def auto_dense_radius(xyz: np.ndarray) -> float:
    """Three times the median nearest-neighbour spacing of the distinct points of ``xyz``
    (n, 3), clipped to [5 mm, 5 cm].

    A foreground-focused sample repeats pixels when the objects have fewer than it asks for
    (:func:`data.sampling.sample_pixels_focused`); counted as they are, the repeats make the
    median spacing 0 and the radius its 5 mm floor, which left two thirds of an object's
    pixels seen from above to no detection. Repeats are counted once.
    """
    xyz = np.unique(np.asarray(xyz, dtype=np.float64), axis=0)
    if len(xyz) < 2:
        return MAX_DENSE_RADIUS
    d, _ = cKDTree(xyz).query(xyz, k=2)
    return float(np.clip(3.0 * np.median(d[:, 1]), MIN_DENSE_RADIUS, MAX_DENSE_RADIUS))


def propagate_labels(depth: np.ndarray, K: np.ndarray, xyz_s: np.ndarray, labels_s: np.ndarray, radius: float,
                     inputs: InputConfig) -> tuple[np.ndarray, np.ndarray]:
    """Labels (H, W) int64 of the original image's valid pixels from sampled points.

    ``xyz_s`` (n, 3) sampled points and ``labels_s`` (n,) their labels (0 none); a valid pixel
    (depth within the input config's range) gets the label of its nearest sampled point
    when that point is closer than ``radius`` metres, else 0. Returns the label image and
    the (H, W, 3) back-projected points. Only pixels inside the labelled points' image
    bounding boxes, grown by the pixel footprint of ``radius``, are searched: a pixel
    outside cannot be within ``radius`` of a labelled point.
    """
    H0, W0 = depth.shape
    valid = (depth >= inputs.min_depth) & (depth <= inputs.max_depth)
    xyz = backproject(np.where(valid, depth, 0), K).astype(np.float64)
    out = np.zeros((H0, W0), dtype=np.int64)
    fg = labels_s > 0
    if not fg.any():
        return out, xyz
    p = xyz_s[fg]
    z = np.maximum(p[:, 2], 1e-6)
    u = K[0, 0] * p[:, 0] / z + K[0, 2]
    v = K[1, 1] * p[:, 1] / z + K[1, 2]
    # Growth: a point within `radius` of a labelled point at depth >= z_min - radius projects
    # within f * radius / (z_min - radius) pixels of it.
    z_near = max(float(z.min()) - radius, inputs.min_depth, 1e-3)
    grow = max(K[0, 0], K[1, 1]) * radius / z_near + 2.0
    region = np.zeros((H0, W0), dtype=bool)
    for lab in np.unique(labels_s[fg]):
        sel = labels_s[fg] == lab
        u0, u1 = int(np.floor(u[sel].min() - grow)), int(np.ceil(u[sel].max() + grow))
        v0, v1 = int(np.floor(v[sel].min() - grow)), int(np.ceil(v[sel].max() + grow))
        region[max(v0, 0): min(v1 + 1, H0), max(u0, 0): min(u1 + 1, W0)] = True
    query = np.flatnonzero((region & valid).ravel())
    if query.size == 0:
        return out, xyz
    dist, nearest = cKDTree(xyz_s).query(xyz.reshape(-1, 3)[query], k=1, distance_upper_bound=radius)
    hit = np.isfinite(dist)
    flat = out.reshape(-1)
    flat[query[hit]] = labels_s[nearest[hit]]
    return out, xyz


def detection_pixels(depth: np.ndarray, K: np.ndarray, xyz_s: np.ndarray, voted: Sequence, inputs: InputConfig,
                     radius: float | None = None) -> list[np.ndarray]:
    """(P_k, 3) back-projected pixels of each of the ``voted`` detections (objects with
    ``point_indices`` into the sampled points ``xyz_s`` (n, 3)), by :func:`propagate_labels`
    on ``depth`` (H, W, metres) with intrinsics ``K``; ``radius`` None is
    :func:`auto_dense_radius` of the sample."""
    labels_s = np.zeros(len(xyz_s), dtype=np.int64)
    for k, v in enumerate(voted):
        labels_s[v.point_indices] = k + 1
    radius = auto_dense_radius(xyz_s) if radius is None else radius
    pix_label, pix_xyz = propagate_labels(depth, K, xyz_s, labels_s, radius, inputs)
    return [pix_xyz[pix_label == k + 1] for k in range(len(voted))]
