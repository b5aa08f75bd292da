"""Side-by-side pictures of an original scene and its twin.

Both scenes are rendered with :class:`data.render.SceneRenderer` (fixed, non-random
appearance so that the two columns are comparable) from a top-down camera and one oblique
camera (:func:`default_cameras`); the PNG has one row per
camera and the columns "original" and "twin" (only the twin when no original is given).
"""

from __future__ import annotations

import gc
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from data.conventions import look_at_opencv

if TYPE_CHECKING:
    from data.objects.database import ObjectDatabase
    from data.scene_spec import SceneSpec


def default_cameras() -> list[tuple[str, np.ndarray]]:
    """(name, T_world_from_cv): top-down (oriented as the dataset's view 0, closer, so the
    objects fill more of the picture) and an oblique view from +x, 40 deg above the table."""
    target = np.array([0.0, 0.0, 0.05])
    top = look_at_opencv(target + [0.0, 0.0, 0.6], target)
    el, r = math.radians(40.0), 0.75
    oblique = look_at_opencv(target + [r * math.cos(el), 0.0, r * math.sin(el)], target)
    return [("top-down", top), ("oblique", oblique)]


def render_views(spec: SceneSpec, db: ObjectDatabase, cameras: list[tuple[str, np.ndarray]],
                 width: int = 320, height: int = 240) -> list[np.ndarray]:
    """uint8 RGB images (height, width, 3) of ``spec`` from each camera."""
    from data.render import RenderConfig, SceneRenderer

    renderer = SceneRenderer(spec, db, RenderConfig(width=width, height=height, randomize=False))
    try:
        return [renderer.render_view(T).rgb.copy() for _, T in cameras]
    finally:
        del renderer
        gc.collect()


def _label(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    out = img.copy()
    scale = max(img.shape[0] / 480.0, 0.35)
    cv2.putText(out, text, (6, int(22 * scale) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.7 * scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (6, int(22 * scale) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.7 * scale, (255, 255, 255), 1,
                cv2.LINE_AA)
    return out


def comparison_image(twin: SceneSpec, db: ObjectDatabase, original: SceneSpec | None = None,
                     width: int = 320, height: int = 240) -> np.ndarray:
    """uint8 RGB grid: rows = cameras, columns = original (if given) and twin."""
    cams = default_cameras()
    columns = []
    if original is not None:
        columns.append([_label(im, f"original {name}") for im, (name, _) in
                        zip(render_views(original, db, cams, width, height), cams, strict=True)])
    columns.append([_label(im, f"twin {name}") for im, (name, _) in
                    zip(render_views(twin, db, cams, width, height), cams, strict=True)])
    rows = [np.concatenate([col[r] for col in columns], axis=1) for r in range(len(cams))]
    return np.concatenate(rows, axis=0)


def save_comparison(path: str | os.PathLike[str], twin: SceneSpec, db: ObjectDatabase,
                    original: SceneSpec | None = None, width: int = 320, height: int = 240) -> Path:
    """Write :func:`comparison_image` as a PNG atomically; returns the path."""
    import cv2

    from data.atomic import write_bytes_atomic

    img = comparison_image(twin, db, original, width, height)
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))
    if not ok:
        raise OSError(f"could not encode {path}")
    return write_bytes_atomic(path, buf.tobytes())
