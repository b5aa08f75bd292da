"""The active-exploration baseline's map: a truncated signed distance volume over the table
(KinectFusion's TSDF without its ICP, as the thesis's KinFu port: every image comes with
its camera pose), built with Open3D's :class:`UniformTSDFVolume`.

Frames and units: world (z up, metres); images in the OpenCV camera convention
(``T_world_cv`` camera to world, depth in metres along the optical axis, 0 = no depth).

The volume is a cube of ``length`` metres and ``resolution`` voxels per side whose lowest
corner is ``origin``. Open3D keeps, per voxel, the signed distance divided by ``sdf_trunc``
(in [-1, 1], positive in front of the surface) and the number of images that saw it:
weight 0 means no image saw the voxel or the space in front of it, the *unobserved* space
that frontier detection (:mod:`grasp.baselines.frontiers`) reasons about.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VoxelGrid:
    """A snapshot of the map: ``tsdf`` (signed distance / ``sdf_trunc``) and ``weight``,
    (R, R, R) indexed [x, y, z]; voxel ``(i, j, k)`` is centred at
    ``origin + (i, j, k) * voxel + voxel / 2`` (world, m)."""

    tsdf: np.ndarray
    weight: np.ndarray
    origin: np.ndarray
    voxel: float
    sdf_trunc: float

    def all_centres(self) -> np.ndarray:
        """World centres (R, R, R, 3) of every voxel."""
        r = np.arange(self.tsdf.shape[0])
        i, j, k = np.meshgrid(r, r, r, indexing="ij")
        return self.centres(np.stack([i, j, k], axis=-1))

    def centres(self, index: np.ndarray) -> np.ndarray:
        """World centres (N, 3) of the voxels ``index`` (N, 3) ints."""
        return self.origin + (np.asarray(index, dtype=np.float64) + 0.5) * self.voxel


class TSDFMap:
    """A cube of ``length`` m with ``resolution`` voxels a side, lowest corner ``origin`` (3,)
    world; ``sdf_trunc`` (m) the truncation distance."""

    def __init__(self, origin: np.ndarray, length: float, resolution: int, sdf_trunc: float):
        import open3d as o3d

        if not length > 0 or resolution < 2 or not sdf_trunc > 0:
            raise ValueError(f"TSDFMap: need length > 0, resolution >= 2, sdf_trunc > 0; got {length}, "
                             f"{resolution}, {sdf_trunc}")
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3)
        self.length, self.resolution, self.sdf_trunc = float(length), int(resolution), float(sdf_trunc)
        self.voxel = self.length / self.resolution
        integration = o3d.pipelines.integration
        self._volume = integration.UniformTSDFVolume(self.length, self.resolution, self.sdf_trunc,
                                                     integration.TSDFVolumeColorType.NoColor,
                                                     self.origin.reshape(3, 1))
        self.images = 0

    def integrate(self, depth: np.ndarray, K: np.ndarray, T_world_cv: np.ndarray, max_depth: float = 3.0) -> None:
        """Fuse one depth image (H, W) m, intrinsics ``K`` (3, 3), camera pose ``T_world_cv`` (4, 4)."""
        import open3d as o3d

        d = np.ascontiguousarray(depth, dtype=np.float32)
        if d.ndim != 2:
            raise ValueError(f"TSDFMap.integrate: depth must be (H, W), got shape {d.shape}")
        h, w = d.shape
        K = np.asarray(K, dtype=np.float64)
        intrinsic = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        colour = o3d.geometry.Image(np.zeros((h, w, 3), dtype=np.uint8))
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            colour, o3d.geometry.Image(d), depth_scale=1.0, depth_trunc=float(max_depth),
            convert_rgb_to_intensity=False)
        self._volume.integrate(rgbd, intrinsic, np.linalg.inv(np.asarray(T_world_cv, dtype=np.float64)))
        self.images += 1

    def grid(self) -> VoxelGrid:
        """The volume as arrays (Open3D stores it x-major, z fastest)."""
        r = self.resolution
        a = np.asarray(self._volume.extract_volume_tsdf()).reshape(r, r, r, 2)
        return VoxelGrid(a[..., 0].copy(), a[..., 1].copy(), self.origin.copy(), self.voxel, self.sdf_trunc)
