"""Training-time augmentation of a frame, before it becomes network inputs.

Two kinds, both label-exact:

* **Colour**: brightness, contrast and saturation jitter of the RGB image (the renders'
  lighting and materials vary per scene, not per view; 80 training scenes are few).
* **Camera roll**: the image turned about the principal point, which is exactly what a
  camera rolled about its optical axis sees (``H = K Rz K^-1`` is affine, depth values do not
  change). Labels and the camera pose turn with it. Views from near straight above have no
  preferred image "up", so they get any roll; the others a small one, which keeps the
  gravity cue of a tilted view (the table's slope across the image).

The frame's coordinate map is dropped (training does not load it).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from data.nocs_format import Frame


@dataclass(frozen=True)
class AugmentConfig:
    """What :func:`augment_frame` does.

    ``colour``: jitter amplitude (each factor drawn from ``1 +- colour``; 0 off);
    ``roll_deg``: largest camera roll of an ordinary view, degrees (0 off);
    ``roll_epochs``: ordinary views are rolled only in the first ``roll_epochs`` epochs (None:
    always); later epochs train on level views, as the test views are (their image "up" is
    the world's, a cue the network may then use);
    ``full_roll_elevation_deg``: views at least this high above the table (90 = straight
    down) get a roll anywhere in +-180 degrees; above 90 disables it.
    """

    colour: float = 0.0
    roll_deg: float = 0.0
    full_roll_elevation_deg: float = 91.0
    roll_epochs: int | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.colour < 1.0:
            raise ValueError(f"AugmentConfig: colour must be in [0, 1), got {self.colour}")
        if not 0.0 <= self.roll_deg <= 180.0:
            raise ValueError(f"AugmentConfig: roll_deg must be in [0, 180], got {self.roll_deg}")

    @property
    def enabled(self) -> bool:
        return self.colour > 0 or self.roll_deg > 0 or self.full_roll_elevation_deg <= 90.0


def camera_elevation_deg(camera_pose: np.ndarray | None) -> float | None:
    """Elevation of a camera's viewing direction below the horizon, degrees (90 = looking
    straight down), from ``T_world_from_cv`` (world z up); None when unknown."""
    if camera_pose is None:
        return None
    forward = np.asarray(camera_pose, dtype=np.float64)[:3, 2]
    return float(np.degrees(np.arcsin(np.clip(-forward[2] / np.linalg.norm(forward), -1.0, 1.0))))


def jitter_colour(rgb: np.ndarray, amplitude: float, rng: np.random.Generator) -> np.ndarray:
    """uint8 RGB with brightness, contrast and saturation each scaled by ``1 +- amplitude``.

    Brightness and contrast (about the image's mean) are one lookup table; saturation
    blends with the grey image. uint8 throughout (a few ms at 640x480).
    """
    b, c, s = 1.0 + rng.uniform(-amplitude, amplitude, size=3)
    mean = float(rgb[::8, ::8].mean()) * b
    lut = np.clip((np.arange(256, dtype=np.float64) * b - mean) * c + mean + 0.5, 0, 255).astype(np.uint8)
    img = cv2.LUT(np.ascontiguousarray(rgb), lut)
    grey = cv2.cvtColor(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
    return cv2.addWeighted(img, float(s), grey, float(1.0 - s), 0.0)


def roll_matrix(angle_rad: float) -> np.ndarray:
    """(4, 4) rotation about the OpenCV camera's z (optical) axis: ``p_new = R p_old``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    R = np.eye(4)
    R[:2, :2] = [[c, -s], [s, c]]
    return R


def roll_frame(frame: Frame, angle_rad: float) -> Frame:
    """The frame a camera rolled by ``angle_rad`` about its optical axis would have taken.

    Pixels move by ``K Rz K^-1`` (image x toward image y for a positive angle); pixels
    that come from outside the image are invalid depth and background.
    """
    K = np.asarray(frame.intrinsics, dtype=np.float64)
    R = roll_matrix(angle_rad)
    A = (K @ R[:3, :3] @ np.linalg.inv(K))[:2]  # affine: the last row of K Rz K^-1 is (0, 0, 1)
    h, w = frame.depth.shape

    def warp(img: np.ndarray, interp: int) -> np.ndarray:
        return cv2.warpAffine(img, A, (w, h), flags=interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    instances = [dataclasses.replace(inst, sRT=(R @ np.asarray(inst.sRT, dtype=np.float64)).astype(np.asarray(inst.sRT).dtype))
                 for inst in frame.instances]
    pose = None if frame.camera_pose is None else np.asarray(frame.camera_pose) @ np.linalg.inv(R)
    return dataclasses.replace(
        frame,
        rgb=warp(frame.rgb, cv2.INTER_LINEAR),
        depth=warp(frame.depth.astype(np.float32), cv2.INTER_NEAREST),
        depth_noisy=None if frame.depth_noisy is None else warp(frame.depth_noisy.astype(np.float32), cv2.INTER_NEAREST),
        mask=warp(frame.mask.astype(np.int32), cv2.INTER_NEAREST),
        coord=None,
        camera_pose=pose,
        instances=instances,
    )


def augment_frame(frame: Frame, cfg: AugmentConfig, rng: np.random.Generator, epoch: int = 0) -> Frame:
    """``frame`` with the augmentations of ``cfg`` drawn from ``rng`` (unchanged when off);
    ``epoch`` (0-based) decides whether ordinary views still roll (``cfg.roll_epochs``)."""
    if not cfg.enabled:
        return frame
    elevation = camera_elevation_deg(frame.camera_pose)
    if elevation is not None and elevation >= cfg.full_roll_elevation_deg:
        frame = roll_frame(frame, rng.uniform(-math.pi, math.pi))
    elif cfg.roll_deg > 0 and (cfg.roll_epochs is None or epoch < cfg.roll_epochs):
        frame = roll_frame(frame, math.radians(rng.uniform(-cfg.roll_deg, cfg.roll_deg)))
    if cfg.colour > 0:
        frame = dataclasses.replace(frame, rgb=jitter_colour(frame.rgb, cfg.colour, rng))
    return frame
