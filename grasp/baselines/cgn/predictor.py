"""Contact-GraspNet on one view: the target's local region in, grasps in the world frame out.

Steps (NVlabs' ``predict_scene_grasps`` with ``local_regions``, thesis 2.5.2):

1. :func:`local_region`: the cube around the target's segmented points, every scene point
   inside it (neighbours and table included: CGN sees the clutter it must avoid);
2. :func:`cut_to` ``num_points`` at random, then the network's frame: the world frame
   (z up) or the OpenCV camera frame, minus the points' mean;
3. one forward pass (:class:`~grasp.baselines.cgn.network.ContactGraspNet`), decoded to
   contacts, approach / baseline directions, widths, confidences;
4. back to the world frame; each contact is an input point, so its label (instance id
   from the segmentation) says whether the grasp is on the target.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from grasp.baselines.cgn.gripper import cgn_grasp_pose
from grasp.config import CGNConfig


@dataclass
class Region:
    """The points fed to the network: ``index`` (K,) into the view's points, the cube's
    ``centre`` (3,) and ``size`` (m, side), world frame."""

    index: np.ndarray
    centre: np.ndarray
    size: float


@dataclass
class Prediction:
    """CGN's grasps on one view, world frame, one per network centre (M = 2048).

    ``poses`` (M, 4, 4): CGN's grasp frame (:func:`~grasp.baselines.cgn.gripper.cgn_grasp_pose`);
    ``contacts`` (M, 3) m; ``approach`` / ``baseline`` (M, 3) unit; ``width`` (M,) m;
    ``confidence`` (M,); ``labels`` (M,): the contacts' instance labels (0 table, -1 unknown);
    ``region``; ``inference_s`` / ``inference_cpu_s``: wall and process CPU seconds of the
    forward pass and decoding (CPU time stays honest when other jobs share the cores).
    """

    poses: np.ndarray
    contacts: np.ndarray
    approach: np.ndarray
    baseline: np.ndarray
    width: np.ndarray
    confidence: np.ndarray
    labels: np.ndarray
    region: Region
    inference_s: float
    inference_cpu_s: float = 0.0

    def on(self, label: int) -> np.ndarray:
        """(M,) bool: grasps whose contact point is a point of instance ``label``."""
        return self.labels == label


def local_region(points: np.ndarray, labels: np.ndarray, target_id: int, cfg: CGNConfig) -> Region:
    """The axis-aligned (world) cube around the target's points of ``points`` (N, 3) with
    ``labels`` (N,): centred on the bounding box of those within ``cfg.outlier_l1_m`` (L1)
    of their median, side ``region_scale`` x its largest extent, clipped to
    ``[region_min_m, region_max_m]``. ``ValueError`` if the target has no point."""
    p = np.asarray(points, dtype=np.float64)
    target = p[np.asarray(labels) == target_id]
    if len(target) == 0:
        raise ValueError(f"local_region: no point of target {target_id} in the view")
    kept = target[np.abs(target - np.median(target, axis=0)).sum(axis=1) < cfg.outlier_l1_m]
    if len(kept) == 0:
        kept = target
    lo, hi = kept.min(axis=0), kept.max(axis=0)
    centre = (lo + hi) / 2.0
    size = float(np.clip(cfg.region_scale * (hi - lo).max(), cfg.region_min_m, cfg.region_max_m))
    inside = np.all(np.abs(p - centre) < size / 2.0, axis=1)
    return Region(np.flatnonzero(inside), centre, size)


def cut_to(n_available: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` indices into ``n_available`` points in random order: a subset without repetition,
    or all of them plus random repeats when there are fewer (NVlabs' ``regularize_pc_point_count``).
    The order matters: the grouping takes each centre's first neighbours by index."""
    if n_available < 1:
        raise ValueError("cut_to: no points")
    if n_available >= n:
        return rng.choice(n_available, size=n, replace=False)
    return rng.permutation(np.concatenate([np.arange(n_available), rng.integers(0, n_available, n - n_available)]))


class CGNPredictor:
    """Runs the pretrained network (loaded once per process unless ``network`` is given)."""

    def __init__(self, cfg: CGNConfig, network=None):
        self.cfg = cfg
        if network is None:
            from grasp.baselines.cgn.weights import shared_network

            network = shared_network(cfg.pyg_self_loops)
        self.network = network

    def predict(self, points: np.ndarray, labels: np.ndarray, target_id: int, seed: list[int] | int,
                T_world_camera: np.ndarray | None = None) -> Prediction:
        """Grasps for ``target_id`` on a view's ``points`` (N, 3, world) with ``labels`` (N,).

        ``seed`` (an int or a list of ints: config seed, scene, target) draws the cut and the
        samplings' first points; ``T_world_camera`` (4x4, OpenCV) is needed for
        ``input_frame: camera``.
        """
        import torch

        from grasp.baselines.cgn.network import decode

        cfg = self.cfg
        p = np.asarray(points, dtype=np.float64)
        lab = np.asarray(labels)
        if p.ndim != 2 or p.shape[1] != 3 or lab.shape != (len(p),):
            raise ValueError(f"CGNPredictor: points (N, 3) and labels (N,) expected, got {p.shape} and {lab.shape}")
        if cfg.local_region:
            region = local_region(p, lab, target_id, cfg)
        else:
            region = Region(np.arange(len(p)), p.mean(axis=0), float("inf"))
        rng = np.random.default_rng(seed)
        index = region.index[cut_to(len(region.index), cfg.num_points, rng)]
        x = p[index]
        if cfg.input_frame == "camera":
            if T_world_camera is None:
                raise ValueError("CGNPredictor: input_frame 'camera' needs T_world_camera")
            R, t = np.asarray(T_world_camera)[:3, :3], np.asarray(T_world_camera)[:3, 3]
            x = (x - t) @ R
        else:
            R, t = np.eye(3), np.zeros(3)
        mean = x.mean(axis=0)
        t0, c0 = time.perf_counter(), time.process_time()
        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        with torch.inference_mode():
            out = self.network(torch.as_tensor(x - mean, dtype=torch.float32), generator=gen)
            g = decode(out, cfg.max_width_m)
        contacts = g.contacts.double().numpy() + mean
        a, b = g.approach.double().numpy(), g.baseline.double().numpy()
        inference_s, inference_cpu_s = time.perf_counter() - t0, time.process_time() - c0
        # back to the world frame (a rotation R and translation t when the input was the camera's)
        contacts, a, b = contacts @ R.T + t, a @ R.T, b @ R.T
        width = g.width.double().numpy()
        poses = cgn_grasp_pose(contacts, a, b, width, cfg.gripper_depth_m)
        return Prediction(poses, contacts, a, b, width, g.confidence.double().numpy(),
                          lab[index[g.centre_index.numpy()]], region, inference_s, inference_cpu_s)
