"""Camera viewpoints on a quarter ellipsoid around the table centre (thesis Figure 3.9b).

The 1201 views are the top-down view plus ``n_rings x n_azimuths`` = 20 x 60 views: rings
of constant elevation between ``min_elevation_deg`` and ``max_elevation_deg``, each with
azimuths spread evenly over a half turn (the quarter of the ellipsoid that faces the
robot-free side of the table). Every camera looks at the table centre.

Test scenes use every 10th view (``interleave(views, 121)``), which keeps the top-down
view (index 0) and samples all rings and azimuths evenly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from data.conventions import look_at_opencv


@dataclass(frozen=True)
class ViewpointConfig:
    """Where the cameras sit.

    ``semi_axes`` (a, b, c) of the ellipsoid in metres along world x, y, z, centred at
    ``target`` (the table centre, a little above the top so the objects fill the view);
    azimuth 0 is world +x; the half turn spans ``azimuth_start_deg .. +180``.
    """

    n_rings: int = 20
    n_azimuths: int = 60
    include_top_down: bool = True
    semi_axes: tuple[float, float, float] = (0.75, 0.75, 0.9)
    target: tuple[float, float, float] = (0.0, 0.0, 0.05)
    min_elevation_deg: float = 20.0
    max_elevation_deg: float = 80.0
    azimuth_start_deg: float = -90.0

    def __post_init__(self) -> None:
        if self.n_rings < 0 or self.n_azimuths < 0:
            raise ValueError("ViewpointConfig: n_rings and n_azimuths must be >= 0")
        if not 0.0 <= self.min_elevation_deg <= self.max_elevation_deg < 90.0:
            raise ValueError(
                "ViewpointConfig: need 0 <= min_elevation_deg <= max_elevation_deg < 90, got "
                f"{self.min_elevation_deg}, {self.max_elevation_deg}"
            )
        if min(self.semi_axes) <= 0:
            raise ValueError(f"ViewpointConfig: semi_axes must be positive, got {self.semi_axes}")

    @property
    def count(self) -> int:
        return int(self.include_top_down) + self.n_rings * self.n_azimuths


def camera_poses(cfg: ViewpointConfig = ViewpointConfig()) -> np.ndarray:
    """(V, 4, 4) ``T_world_from_cv`` of every view, top-down first, then ring by ring.

    The top-down camera's image up direction is world +x (away from the robot base).
    """
    a, b, c = cfg.semi_axes
    target = np.asarray(cfg.target, dtype=np.float64)
    poses = []
    if cfg.include_top_down:
        poses.append(look_at_opencv(target + [0.0, 0.0, c], target))
    if cfg.n_rings:
        elevations = np.linspace(cfg.min_elevation_deg, cfg.max_elevation_deg, cfg.n_rings)
        # Half-open azimuth range: n evenly spaced views over 180 degrees including both ends.
        azimuths = cfg.azimuth_start_deg + np.linspace(0.0, 180.0, cfg.n_azimuths)
        for el in np.radians(elevations):
            for az in np.radians(azimuths):
                eye = target + [
                    a * math.cos(el) * math.cos(az),
                    b * math.cos(el) * math.sin(az),
                    c * math.sin(el),
                ]
                poses.append(look_at_opencv(eye, target))
    return np.stack(poses) if poses else np.zeros((0, 4, 4))


def interleave(n_views: int, n_keep: int) -> np.ndarray:
    """Indices of ``n_keep`` views taken at an even stride from ``n_views`` (index 0 kept).

    With 1201 views and 121 kept the stride is 10: views 0, 10, ..., 1200.
    """
    if not 0 < n_keep <= n_views:
        raise ValueError(f"interleave: need 0 < n_keep <= n_views, got {n_keep}, {n_views}")
    if n_keep == 1:
        return np.zeros(1, dtype=np.int64)
    stride = (n_views - 1) / (n_keep - 1)
    return np.round(np.arange(n_keep) * stride).astype(np.int64)
