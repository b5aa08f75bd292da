"""Ground-truth ("oracle") detections from a generated frame's sidecar, optionally perturbed.

They stand in for the pose network so that the reconstruction can be developed, tested and
measured on its own: the class, 9-DoF pose and handle visibility come from the frame's
labels, the observed points from the instance mask and the chosen depth (clean render or
SimKinect noise), exactly as the network's detections would carry them.

Pose noise (:class:`PoseNoise`) imitates a pose estimator's errors, applied in the camera
frame about the box centre:

* rotation: ``R <- exp([w]) R`` with ``w ~ N(0, (rot_deg / sqrt 3)^2 I_3)`` (radians), so
  ``rot_deg`` is the RMS rotation error;
* translation: ``t <- t + e`` with ``e ~ N(0, (trans_m / sqrt 3)^2 I_3)``: ``trans_m`` is
  the RMS centre error;
* size: each metric extent is multiplied by ``exp(N(0, scale_frac^2))`` independently, so
  both the size and the aspect ratio are off by about ``scale_frac``.

The default 5 deg / 1 cm / 5 % is close to FFB6D-8OBB's errors on these scenes in the
thesis (Figure 3.11, top-down: 0.9 cm mean translation error; most detections within
5 deg 5 cm; the rotation error's mean, 13 deg, is dominated by a few flipped objects, which
this Gaussian model deliberately does not imitate).

Every object's noise is drawn from ``default_rng([seed, scene, view, instance])``: it does
not depend on the other objects or on their order.
"""

from __future__ import annotations

import logging
import math
import zlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

from data.conventions import backproject, make_sRT, split_sRT
from data.rotations import so3_exp

if TYPE_CHECKING:
    from data.nocs_format import Frame
    from posenet.detection import Detection

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PoseNoise:
    """RMS rotation error (degrees), RMS translation error (metres), size error (fraction)."""

    rot_deg: float = 5.0
    trans_m: float = 0.01
    scale_frac: float = 0.05

    def __post_init__(self) -> None:
        for name in ("rot_deg", "trans_m", "scale_frac"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"PoseNoise.{name} must be finite and >= 0, got {v!r}")

    @classmethod
    def parse(cls, text: str) -> PoseNoise | None:
        """``"rot_deg,trans_m,scale_frac"`` (e.g. ``"5,0.01,0.05"``); ``"0"``/``"none"`` -> None."""
        t = text.strip().lower()
        if t in ("0", "none", "off", ""):
            return None
        try:
            vals = [float(v) for v in t.split(",")]
        except ValueError:
            raise ValueError(f"--pose-noise must be rot_deg,trans_m,scale_frac (e.g. 5,0.01,0.05), got {text!r}") from None
        if len(vals) != 3:
            raise ValueError(f"--pose-noise needs 3 comma-separated values rot_deg,trans_m,scale_frac, got {text!r}")
        noise = cls(*vals)
        return None if noise.is_zero else noise

    @property
    def is_zero(self) -> bool:
        return self.rot_deg == 0 and self.trans_m == 0 and self.scale_frac == 0


@dataclass(frozen=True)
class OracleConfig:
    """``noise`` None = exact ground truth; ``erode_px`` shrinks each instance mask first
    (depth at object borders mixes object and table, with SimKinect more so); ``seed``
    seeds the noise."""

    noise: PoseNoise | None = field(default_factory=PoseNoise)
    erode_px: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.erode_px < 0:
            raise ValueError(f"OracleConfig.erode_px must be >= 0, got {self.erode_px}")


def perturb_pose(sRT: np.ndarray, scales: np.ndarray, noise: PoseNoise,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, dict]:
    """Noisy ``(sRT, scales)`` and a record of what was applied (see the module docstring)."""
    R, t, s = split_sRT(sRT)
    w = rng.normal(0.0, math.radians(noise.rot_deg) / math.sqrt(3), 3)
    e = rng.normal(0.0, noise.trans_m / math.sqrt(3), 3)
    f = np.exp(rng.normal(0.0, noise.scale_frac, 3))
    ext = s * np.asarray(scales, dtype=np.float64) * f
    diag = float(np.linalg.norm(ext))
    R2 = so3_exp(w) @ R
    applied = {"rot_deg": math.degrees(float(np.linalg.norm(w))), "trans_m": float(np.linalg.norm(e)),
               "extent_factors": f.tolist()}
    return make_sRT(R2, t + e, diag), ext / diag, applied


def instance_rng(seed: int, scene_id: str, view: int | str, instance_id: int) -> np.random.Generator:
    """The noise generator of one object in one view."""
    return np.random.default_rng([seed, zlib.crc32(str(scene_id).encode()), zlib.crc32(str(view).encode()),
                                  int(instance_id)])


def observed_points(frame: Frame, instance_mask: np.ndarray, depth: np.ndarray, erode_px: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) camera-frame points of a mask (eroded by ``erode_px`` when anything is left)
    and the mask actually used."""
    m = instance_mask
    if erode_px > 0:
        import cv2

        k = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
        eroded = cv2.erode(m.astype(np.uint8), k).astype(bool)
        if (eroded & (depth > 0)).sum() >= 10:
            m = eroded
    sel = m & (depth > 0)
    return backproject(depth, frame.intrinsics)[sel].astype(np.float64), m


def oracle_detections(frame: Frame, depth: Literal["clean", "noisy"] = "noisy",
                      cfg: OracleConfig = OracleConfig()) -> list[Detection]:
    """One :class:`~posenet.detection.Detection` per labelled instance of ``frame``.

    Score 1; ``instance_id`` is the ground-truth instance id; ``info`` records the source
    frame and the noise applied. Instances without a single valid depth pixel still yield a
    detection with no points (the matcher then skips them with a reason).
    """
    from posenet.detection import Detection
    from recon.support import frame_depth

    d = frame_depth(frame, depth)
    scene_id = str(frame.info.get("scene_id", ""))
    view = frame.info.get("view", frame.frame_id)
    out = []
    for inst in frame.instances:
        mask = frame.mask == inst.instance_id
        points, used = observed_points(frame, mask, d, cfg.erode_px)
        sRT, scales = np.asarray(inst.sRT, dtype=np.float64), np.asarray(inst.scales, dtype=np.float64)
        info = {"source": "oracle", "scene_id": scene_id, "frame_id": frame.frame_id, "view": view,
                "depth": depth, "model_id_gt": inst.model_id}
        if cfg.noise is not None and not cfg.noise.is_zero:
            sRT, scales, applied = perturb_pose(sRT, scales, cfg.noise, instance_rng(cfg.seed, scene_id, view, inst.instance_id))
            info["noise"] = applied
        out.append(Detection(class_id=inst.class_id, score=1.0, sRT=sRT, scales=scales, points=points, mask=used,
                             handle_visible=bool(inst.handle_visible), instance_id=int(inst.instance_id), info=info))
    return out
