"""Material palettes and procedural label textures of the generators.

Colours are picked in sRGB (what people name: "cobalt blue", "bottle green") and converted
to linear RGB for :class:`~data.objects.model.Material`. Textures are sRGB-encoded RGB
images (H, W, 3) uint8, drawn with OpenCV so that a seed gives the same pixels everywhere.
"""

from __future__ import annotations

import cv2
import numpy as np

from data.objects.model import Material


def srgb_to_linear(c: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """IEC 61966-2-1 decoding of sRGB values in [0, 1]."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def material(rgb_srgb: tuple[float, float, float], roughness: float, metallic: float, texture=None) -> Material:
    """A :class:`Material` from an sRGB colour (alpha 1)."""
    lin = srgb_to_linear(rgb_srgb)
    return Material((round(float(lin[0]), 6), round(float(lin[1]), 6), round(float(lin[2]), 6), 1.0),
                    round(float(np.clip(roughness, 0, 1)), 6), round(float(np.clip(metallic, 0, 1)), 6), texture)


def jitter(rng: np.random.Generator, rgb: tuple[float, float, float], amount: float = 0.06) -> tuple[float, float, float]:
    """Colour ``rgb`` (sRGB) perturbed by up to ``amount`` per channel."""
    return tuple(float(np.clip(c + rng.uniform(-amount, amount), 0.0, 1.0)) for c in rgb)  # type: ignore[return-value]


def pick(rng: np.random.Generator, palette: dict[str, tuple[float, float, float]]) -> tuple[str, tuple[float, float, float]]:
    """A (name, sRGB colour) drawn uniformly from a palette, slightly jittered."""
    names = sorted(palette)
    name = names[int(rng.integers(len(names)))]
    return name, jitter(rng, palette[name], 0.04)


# sRGB palettes (approximate real-world colours).
GLASS = {"green": (0.10, 0.32, 0.14), "amber": (0.42, 0.22, 0.06), "flint": (0.78, 0.82, 0.80),
         "dark_green": (0.05, 0.18, 0.08), "blue": (0.15, 0.30, 0.55)}
PET = {"clear": (0.80, 0.86, 0.90), "light_blue": (0.62, 0.78, 0.92), "green": (0.45, 0.70, 0.45),
       "brown": (0.45, 0.28, 0.14)}
PLASTIC = {"white": (0.92, 0.92, 0.90), "red": (0.80, 0.10, 0.08), "blue": (0.10, 0.30, 0.75),
           "yellow": (0.95, 0.78, 0.10), "black": (0.08, 0.08, 0.08), "green": (0.15, 0.55, 0.20),
           "orange": (0.95, 0.45, 0.08)}
CERAMIC = {"white": (0.93, 0.92, 0.88), "cream": (0.93, 0.87, 0.72), "black": (0.10, 0.10, 0.11),
           "cobalt": (0.12, 0.25, 0.62), "sage": (0.55, 0.65, 0.52), "terracotta": (0.72, 0.38, 0.25),
           "red": (0.70, 0.12, 0.12), "yellow": (0.93, 0.78, 0.30), "grey": (0.55, 0.56, 0.58),
           "teal": (0.10, 0.50, 0.52), "pink": (0.90, 0.62, 0.66), "navy": (0.10, 0.14, 0.32)}
METAL = {"aluminium": (0.91, 0.92, 0.92), "tin": (0.80, 0.80, 0.78), "gold": (0.95, 0.78, 0.40),
         "steel": (0.70, 0.70, 0.72)}
INK = {"red": (0.80, 0.08, 0.10), "blue": (0.08, 0.25, 0.70), "green": (0.10, 0.55, 0.25),
       "black": (0.06, 0.06, 0.06), "white": (0.96, 0.96, 0.94), "yellow": (0.98, 0.80, 0.10),
       "orange": (0.97, 0.50, 0.08), "purple": (0.45, 0.15, 0.55), "silver": (0.75, 0.76, 0.78),
       "cream": (0.95, 0.90, 0.75)}


def _bgr(rgb: tuple[float, float, float]) -> tuple[int, int, int]:
    return int(round(rgb[2] * 255)), int(round(rgb[1] * 255)), int(round(rgb[0] * 255))


def label_texture(rng: np.random.Generator, width: int = 512, height: int = 256) -> np.ndarray:
    """A printed label wrapping around a can or bottle: (height, width, 3) uint8 sRGB RGB.

    Background colour, horizontal bands, a logo (ellipse or disc with a stripe) repeated
    around the circumference, and blocks of pseudo-text, so that the rotation of a
    symmetric object is visible in RGB as on real packaging.
    """
    names = sorted(INK)
    cols = [jitter(rng, INK[names[i]], 0.05) for i in rng.choice(len(names), 3, replace=False)]
    bg, c1, c2 = cols
    img = np.empty((height, width, 3), np.uint8)
    img[:] = _bgr(bg)
    for _ in range(int(rng.integers(1, 4))):
        y = int(rng.integers(0, height - 8))
        h = int(rng.integers(4, max(6, height // 6)))
        cv2.rectangle(img, (0, y), (width - 1, min(height - 1, y + h)), _bgr(c1 if rng.random() < 0.6 else c2), -1)
    if rng.random() < 0.5:  # a wave band
        xs = np.arange(0, width + 8, 8)
        y0, amp = rng.uniform(0.25, 0.75) * height, rng.uniform(0.03, 0.1) * height
        pts = np.stack([xs, y0 + amp * np.sin(xs / width * 2 * np.pi * int(rng.integers(1, 4)))], 1)
        cv2.polylines(img, [pts.astype(np.int32)], False, _bgr(c2), int(rng.integers(3, 10)))
    repeats = int(rng.integers(1, 3))
    for k in range(repeats):
        cx = int((k + 0.5) * width / repeats + rng.uniform(-0.05, 0.05) * width)
        cy = int(rng.uniform(0.4, 0.6) * height)
        ax = (int(rng.uniform(0.08, 0.16) * width / repeats * 2), int(rng.uniform(0.15, 0.3) * height))
        cv2.ellipse(img, (cx, cy), ax, 0, 0, 360, _bgr(c2), -1)
        cv2.ellipse(img, (cx, cy), (int(ax[0] * 0.75), int(ax[1] * 0.75)), 0, 0, 360, _bgr(c1), -1)
        for line in range(int(rng.integers(2, 5))):  # pseudo-text lines inside the logo
            ly = cy - ax[1] // 2 + line * max(4, ax[1] // 3)
            lw = int(ax[0] * rng.uniform(0.6, 1.2))
            cv2.rectangle(img, (cx - lw // 2, ly), (cx + lw // 2, ly + max(2, ax[1] // 8)), _bgr(bg), -1)
    for _ in range(int(rng.integers(3, 8))):  # small print
        x = int(rng.integers(0, width - 40))
        y = int(rng.integers(0, height - 6))
        cv2.rectangle(img, (x, y), (x + int(rng.integers(15, 60)), y + 3), _bgr(c2), -1)
    return np.ascontiguousarray(img[..., ::-1])


def stripe_texture(rng: np.random.Generator, base: tuple[float, float, float], width: int = 256,
                   height: int = 128) -> np.ndarray:
    """Decor for a mug or bowl: bands, dots or a plain glaze band on ``base`` (sRGB)."""
    names = sorted(INK)
    ink = jitter(rng, INK[names[int(rng.integers(len(names)))]], 0.05)
    img = np.empty((height, width, 3), np.uint8)
    img[:] = _bgr(base)
    kind = int(rng.integers(3))
    if kind == 0:
        for _ in range(int(rng.integers(1, 4))):
            y = int(rng.integers(0, height - 6))
            cv2.rectangle(img, (0, y), (width - 1, y + int(rng.integers(3, 14))), _bgr(ink), -1)
    elif kind == 1:
        step = int(rng.integers(16, 40))
        rad = int(rng.integers(3, max(4, step // 3)))
        for yy in range(step // 2, height, step):
            for xx in range((yy // step % 2) * step // 2, width, step):
                cv2.circle(img, (xx, yy), rad, _bgr(ink), -1)
    else:
        n = int(rng.integers(3, 9))
        for k in range(n):
            x = int((k + 0.5) * width / n)
            cv2.line(img, (x, 0), (x, height - 1), _bgr(ink), int(rng.integers(2, 8)))
    return np.ascontiguousarray(img[..., ::-1])


def png_bytes(rgb: np.ndarray) -> bytes:
    """PNG encoding of an RGB uint8 image (OpenCV; no timestamps, reproducible)."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
