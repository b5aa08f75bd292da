"""Parameters of the SimKinect noise model and the checks shared by its implementations."""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

MAX_SIDE = 32767
"""Largest image side: ``cv2.remap`` stores source coordinates as int16."""


def _is_real(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


@dataclass(frozen=True)
class KinectNoiseParams:
    """Constants of the SimKinect model (defaults: ankurhanda/simkinect ``add_noise.py``).

    Units: disparity in pixels, depth in metres, ``focal_baseline`` in pixel * metre.
    """

    focal_baseline: float = 480.0 * 0.075
    """Focal length (px) times projector-camera baseline (m): ``disparity = fb / depth``.
    Derive it from the rendering camera as ``K[0, 0] * 0.075``."""
    shift_std: float = 0.5
    """Standard deviation (px) of the Gaussian pixel shifts (step 1)."""
    disparity_steps: int = 8
    """Disparity is quantised to ``1 / disparity_steps`` px; a power of two keeps every
    window sum exact, which is what makes the fast and reference paths bit-identical."""
    invalid_disparity: float = 99999999.9
    """Marker of an invalid disparity; any disparity ``>=`` it is invalid."""
    window: int = 9
    """Side (px, odd) of the correlation window of ``filterDisp``."""
    weight_scale: float = 1.2
    """Window weights are ``1 / (r^2 * weight_scale^2)``, the centre's 1."""
    dot_ratio: float = 1.2
    """Both window tests need a dot mass ``> total dot mass / dot_ratio``."""
    inlier_distance: float = 0.1
    """A valid pixel is an inlier if ``|d - mean| * weight < inlier_distance`` (px)."""
    fill_radius_sq: int = 9
    """An accepted dot fills the pixels with ``r^2 <= fill_radius_sq`` around it."""
    depth_epsilon: float = 1e-10
    """Added to the depth before the division, as in the original."""
    noise_numerator: float = 35130.0
    """Constant of the final disparity-like noise: ``k / round(k / round(depth * scale) + ...)``."""
    noise_std: float = 1.0 / 6.0
    """Factor of the standard normal draw in the final noise (the original's ``1.0 / 6.0``)."""
    noise_depth_scale: float = 100.0
    """Depth units per metre in the final noise (cm; the original suggests 100 to 200)."""

    def __post_init__(self) -> None:
        def positive_finite(name: str) -> None:
            v = getattr(self, name)
            if not (_is_real(v) and math.isfinite(v) and v > 0):
                raise ValueError(f"KinectNoiseParams.{name} must be a finite number > 0, got {v!r}")

        for name in (
            "focal_baseline",
            "invalid_disparity",
            "weight_scale",
            "dot_ratio",
            "inlier_distance",
            "depth_epsilon",
            "noise_numerator",
            "noise_depth_scale",
        ):
            positive_finite(name)
        for name in ("shift_std", "noise_std"):
            v = getattr(self, name)
            if not (_is_real(v) and math.isfinite(v) and v >= 0):
                raise ValueError(f"KinectNoiseParams.{name} must be a finite number >= 0, got {v!r}")
        steps = self.disparity_steps
        if not (_is_int(steps) and 1 <= steps <= 1024 and steps & (steps - 1) == 0):
            raise ValueError(
                f"KinectNoiseParams.disparity_steps must be a power of two in [1, 1024], got {steps!r}"
            )
        if not (_is_int(self.window) and self.window >= 3 and self.window % 2 == 1):
            raise ValueError(f"KinectNoiseParams.window must be an odd integer >= 3, got {self.window!r}")
        half = self.window // 2
        r2 = self.fill_radius_sq
        if not (_is_int(r2) and 0 <= r2 <= half * half):
            raise ValueError(
                f"KinectNoiseParams.fill_radius_sq must be an integer in [0, {half * half}] "
                f"(the fill disc must fit in the {self.window}x{self.window} window), got {r2!r}"
            )


def resolve_params(params: KinectNoiseParams | None, overrides: dict[str, Any]) -> KinectNoiseParams:
    """``params`` (default ``KinectNoiseParams()``) with keyword overrides applied."""
    base = KinectNoiseParams() if params is None else params
    if not isinstance(base, KinectNoiseParams):
        raise TypeError(f"params must be a KinectNoiseParams, got {type(base).__name__}")
    if not overrides:
        return base
    known = {f.name for f in dataclasses.fields(KinectNoiseParams)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown SimKinect parameter(s) {unknown}; expected some of {sorted(known)}")
    return dataclasses.replace(base, **overrides)


def checked_generator(rng: Any) -> np.random.Generator:
    """``rng`` if it is a ``numpy.random.Generator``; ``TypeError`` naming its type otherwise."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            f"rng must be a numpy.random.Generator (e.g. np.random.default_rng(seed)), got {type(rng).__name__}"
        )
    return rng


def validated_depth(depth: Any, name: str = "depth") -> np.ndarray:
    """``depth`` as an array after checking it is a non-empty 2-D floating-point image.

    Raises ``ValueError`` naming the problem (shape, dtype or size); values are not touched.
    """
    arr = np.asarray(depth)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D (H, W) depth image, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(
            f"{name} must be floating-point metres (float32), got dtype {arr.dtype}; "
            "convert a millimetre PNG with depth_mm.astype(np.float32) / 1000"
        )
    h, w = arr.shape
    if h == 0 or w == 0 or h > MAX_SIDE or w > MAX_SIDE:
        raise ValueError(f"{name} must be between 1x1 and {MAX_SIDE}x{MAX_SIDE} pixels, got {h}x{w}")
    return arr


def checked_depth(depth: Any, name: str = "depth") -> np.ndarray:
    """float64 copy of an (H, W) float depth image (m) with NaN, inf and negatives set to 0.

    Raises ``ValueError`` for anything but a non-empty 2-D floating-point array.
    """
    out = validated_depth(depth, name).astype(np.float64)
    out[~(out >= 0) | ~np.isfinite(out)] = 0.0  # NaN fails >= 0
    return out
