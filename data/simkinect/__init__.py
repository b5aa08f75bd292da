"""SimKinect depth noise (Handa et al. 2014; ankurhanda/simkinect ``add_noise.py``).

Turns a clean rendered depth image (float metres, 0 = invalid) into a Kinect-like one:

1. **Pixel shifts**: ``shifts = rng.normal(0, 0.5, (H, W, 2))`` (channel 0 x, 1 y) cast to
   float32 are added to the pixel grid, clipped to ``[0, W]`` / ``[0, H]``, and the depth is
   resampled with ``cv2.remap`` (bilinear, coordinates on a 1/32 px grid, outside
   neighbours 0, so edge pixels blend toward zero depth).
2. **Disparity**: ``d = round(fb / (depth + 1e-10) * 8) / 8`` with ``fb = 480 * 0.075``
   (focal length x baseline, px * m); zero depth is invalid (``99999999.9``).
3. **filterDisp** over a 9x9 window and the dot pattern (:func:`dot_pattern`): for each
   window centred on a dot, test 1: the dot mass on valid pixels > total dot mass / 1.2;
   test 2: the dot mass on valid pixels with ``|d - mean| * w < 0.1`` (``mean`` over the
   valid window pixels, ``w = 1 / (r^2 1.2^2)``, centre 1) > total / 1.2. An accepted
   centre keeps its disparity and fills the pixels within ``r^2 <= 9``: every pixel takes
   the accepted dot nearest to it, ties to the first in raster order. The rest is invalid.
4. **Back to depth**: ``fb / d``; invalid -> 0.
5. **Final noise**: ``(35130 / round(35130 / round(100 z) + n / 6 + 0.5)) / 100`` with
   ``n = rng.normal(size=(H, W))`` drawn after the shifts; invalid stays 0.

:func:`add_kinect_noise` (compiled numba kernels and numpy's own PCG64 normals, compiled
in :mod:`data.simkinect.normals`; about 170x faster on one core; a vectorised numpy +
OpenCV twin is kept as a cross-check) and :func:`add_kinect_noise_reference` (the
sequential loops, the executable spec) give bit-identical results for the same input and
generator state; :func:`add_kinect_noise_torch` is the batched torch version for the
training device (torch's own draws; bit-identical to numpy on the same draws). Constants
live in :class:`KinectNoiseParams`; for a rendering camera with intrinsics ``K`` use
``focal_baseline = K[0, 0] * 0.075``.

The one deliberate difference from the original algorithm
----------------------------------------------------------
Where a window's dots pass both tests but its centre pixel is invalid, the original
fails an ``assert``; here that centre is skipped (not accepted, nothing filled), as the
C++ SimKinect does. Only the outcome "crash" changes; every other result is the same.

Interface consequences (same model, different packaging)
--------------------------------------------------------
* In and out are float metres (the original read uint16 / 5000 and wrote * 5000 as
  uint16); all arithmetic is float64 as in the original. NaN, inf and negative input
  depths are set to 0 (invalid) before step 1.
* The original relies on ``fb / 1e-10`` exceeding the invalid marker; zero resampled depth
  is marked invalid explicitly, which only matters for ``focal_baseline < 0.01``. A
  disparity that rounds to 0 (depth beyond ``16 fb`` m) and a non-positive or non-finite
  final value are 0 instead of inf or garbage.
* The original dot pattern image is not available: :func:`dot_pattern` is a deterministic
  stand-in with the same statistics, tiled for images larger than 495x633 (the original
  produces nothing beyond its pattern).

Quirks of the original that are kept
------------------------------------
* The window loop stops one short (top-left corners ``0 .. H - 10``), so rows 0, H-2, H-1
  and columns 0, W-2, W-1 are always invalid, and images under 10 px a side come out all 0.
* Pixels next to invalid ones are resampled toward zero depth in step 1 (large, valid
  disparities) and are then mostly rejected by the window tests.
"""

from typing import Any

from data.simkinect.fast import add_kinect_noise
from data.simkinect.params import KinectNoiseParams
from data.simkinect.pattern import dot_pattern
from data.simkinect.reference import add_kinect_noise_reference


def __getattr__(name: str) -> Any:
    # torch is imported only when the torch version is asked for: dataset workers that
    # use the numpy path then start without paying for the torch import.
    if name == "add_kinect_noise_torch":
        from data.simkinect.torch_noise import add_kinect_noise_torch

        return add_kinect_noise_torch
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "KinectNoiseParams",
    "add_kinect_noise",
    "add_kinect_noise_reference",
    "add_kinect_noise_torch",
    "dot_pattern",
]
