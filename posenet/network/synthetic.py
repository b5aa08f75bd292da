"""Synthetic box scenes in the data module's batch contract, for tests and benchmarks.

Each frame ray-casts a few oriented boxes (random class, extents, pose) in front of a
background plane through a pinhole camera, so that every input the network needs
(``rgb``, ``xyz_map``, ``cloud``, ``choose``, ``intrinsics``) and every target
(``labels``, ``instance_labels``, ``ctr_offsets``, ``kp_offsets``, ``gt_*``) is exact and
consistent with :mod:`data.conventions` (OpenCV camera, NOCS ``sRT``/``scales``, corner
order). It is not a substitute for the rendered dataset: it exists so that the network,
losses and voting can be checked against known answers without any data on disk.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from data.conventions import NOCS_CORNER_SIGNS, TABLETOP_CLASS_IDS

CLASS_COLOURS = {0: (0.45, 0.42, 0.40), 1: (0.2, 0.6, 0.3), 2: (0.8, 0.8, 0.75), 3: (0.1, 0.1, 0.1),
                 4: (0.75, 0.2, 0.2), 5: (0.3, 0.3, 0.35), 6: (0.2, 0.35, 0.8)}


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniform random 3x3 rotation (QR of a Gaussian matrix, sign-fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _place_boxes(rng: np.random.Generator, n: int, fx: float, width: int, height: int) -> list[tuple]:
    """(R, centre, extents) of n boxes spread on a grid across the view, 0.6-0.9 m away."""
    cols = max(1, math.ceil(math.sqrt(n * width / height)))
    rows = max(1, math.ceil(n / cols))
    cells = rng.permutation(rows * cols)[:n]
    boxes = []
    for c in cells:
        i, j = divmod(int(c), cols)
        z = rng.uniform(0.6, 0.9)
        # Cell centre in normalised image coordinates, kept away from the borders.
        u = (j + 0.5) / cols * 0.8 + 0.1
        v = (i + 0.5) / rows * 0.8 + 0.1
        x = (u - 0.5) * width / fx * z
        y = (v - 0.5) * height / fx * z
        cell_size = min(width / cols, height / rows) / fx * z  # metres spanned by a cell
        ext = rng.uniform(0.3, 0.6, size=3) * cell_size
        boxes.append((random_rotation(rng), np.array([x, y, z]), ext))
    return boxes


def synthetic_box_batch(
    batch_size: int,
    height: int,
    width: int,
    n_points: int,
    n_objects: int = 3,
    max_instances: int | None = None,
    seed: int = 0,
    class_ids: tuple[int, ...] = TABLETOP_CLASS_IDS,
) -> dict[str, torch.Tensor]:
    """A collated batch of ``batch_size`` synthetic frames (see module docstring).

    Points are drawn uniformly without replacement from the pixels with depth (with
    replacement when there are fewer than ``n_points``) and shuffled, like the data module.
    ``max_instances`` (default ``n_objects``) pads the ``gt_*`` fields.
    """
    M = max_instances if max_instances is not None else n_objects
    if n_objects > M:
        raise ValueError(f"n_objects={n_objects} exceeds max_instances={M}")
    rng = np.random.default_rng(seed)
    fx = 0.9 * width
    K = np.array([[fx, 0.0, (width - 1) / 2], [0.0, fx, (height - 1) / 2], [0.0, 0.0, 1.0]])
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    rays = np.stack([(u - K[0, 2]) / fx, (v - K[1, 2]) / fx, np.ones_like(u, dtype=float)], -1).reshape(-1, 3)
    P = rays.shape[0]

    out: dict[str, list] = {k: [] for k in (
        "rgb", "xyz_map", "cloud", "choose", "intrinsics", "labels", "instance_labels", "ctr_offsets",
        "kp_offsets", "gt_class_ids", "gt_sRT", "gt_scales", "gt_handle_visible", "gt_instance_ids")}
    for _ in range(batch_size):
        boxes = _place_boxes(rng, n_objects, fx, width, height)
        # Background: a plane at 1.1-1.3 m, slightly tilted, facing the camera.
        n_bg = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.4, -0.1), -1.0])
        n_bg /= np.linalg.norm(n_bg)
        d_bg = rng.uniform(1.1, 1.3)
        depth_t = (-d_bg) / (rays @ n_bg)  # plane n.x = -d  (n points toward the camera)
        t_hit = depth_t.copy()
        normal = np.broadcast_to(n_bg, (P, 3)).copy()
        inst = np.zeros(P, dtype=np.int64)
        for b, (R, c, ext) in enumerate(boxes, start=1):
            # Slab test in the box frame: ray p(t) = t * ray.
            o = R.T @ (-c)
            dvec = rays @ R  # ray directions in the box frame (rows = R^T ray)
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = (-ext / 2 - o) / dvec
                t2 = (ext / 2 - o) / dvec
            tmin = np.minimum(t1, t2)
            tmax = np.maximum(t1, t2)
            t_near = np.nanmax(tmin, axis=1)
            t_far = np.nanmin(tmax, axis=1)
            hit = (t_near <= t_far) & (t_near > 0) & (t_near < t_hit)
            axis = np.nanargmax(tmin, axis=1)
            t_hit = np.where(hit, t_near, t_hit)
            inst = np.where(hit, b, inst)
            face_n = np.zeros((P, 3))
            face_n[np.arange(P), axis] = -np.sign(dvec[np.arange(P), axis])
            normal = np.where(hit[:, None], face_n @ R.T, normal)
        xyz = rays * t_hit[:, None]  # z = t because rays have z = 1
        valid = np.isfinite(t_hit) & (t_hit > 0)
        xyz[~valid] = 0.0
        cls_of_inst = np.zeros(n_objects + 1, dtype=np.int64)
        cls_of_inst[1:] = rng.choice(class_ids, size=n_objects)
        label = cls_of_inst[inst]
        colours = np.array([CLASS_COLOURS[int(c)] for c in cls_of_inst])
        rgb = np.clip(colours[inst] * (0.6 + 0.4 * np.abs(normal[:, 2:3])) + rng.normal(0, 0.03, (P, 3)), 0, 1)

        valid_idx = np.flatnonzero(valid)
        replace = valid_idx.size < n_points
        choose = rng.choice(valid_idx, size=n_points, replace=replace)
        rng.shuffle(choose)
        pts = xyz[choose]
        cloud = np.concatenate([pts, rgb[choose], normal[choose]], axis=1)
        inst_pt = inst[choose]
        ctr = np.zeros((n_points, 3))
        kps = np.zeros((n_points, 8, 3))
        gt_cls = np.zeros(M, dtype=np.int64)
        gt_sRT = np.zeros((M, 4, 4))
        gt_scales = np.zeros((M, 3))
        gt_ids = np.zeros(M, dtype=np.int64)
        for b, (R, c, ext) in enumerate(boxes, start=1):
            s = float(np.linalg.norm(ext))
            sRT = np.eye(4)
            sRT[:3, :3] = s * R
            sRT[:3, 3] = c
            corners = c + (NOCS_CORNER_SIGNS * ext / 2) @ R.T
            m = inst_pt == b
            ctr[m] = pts[m] - c
            kps[m] = pts[m][:, None, :] - corners[None]
            gt_cls[b - 1], gt_sRT[b - 1], gt_scales[b - 1], gt_ids[b - 1] = cls_of_inst[b], sRT, ext / s, b
        out["rgb"].append(rgb.reshape(height, width, 3).transpose(2, 0, 1))
        out["xyz_map"].append(xyz.reshape(height, width, 3).transpose(2, 0, 1))
        out["cloud"].append(cloud)
        out["choose"].append(choose)
        out["intrinsics"].append(K)
        out["labels"].append(label[choose])
        out["instance_labels"].append(inst_pt)
        out["ctr_offsets"].append(ctr)
        out["kp_offsets"].append(kps)
        out["gt_class_ids"].append(gt_cls)
        out["gt_sRT"].append(gt_sRT)
        out["gt_scales"].append(gt_scales)
        out["gt_handle_visible"].append(np.ones(M, dtype=bool))
        out["gt_instance_ids"].append(gt_ids)
    batch = {}
    for k, vals in out.items():
        arr = np.stack(vals)
        if arr.dtype == np.float64:
            arr = arr.astype(np.float32)
        batch[k] = torch.from_numpy(np.ascontiguousarray(arr))
    return batch
