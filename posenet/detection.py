"""``Detection``: one predicted object instance, the type the reconstruction consumes.

Everything is in the camera frame of the image it was predicted from (OpenCV, metres).
``sRT`` and ``scales`` follow the NOCS 9-DoF convention of :mod:`data.conventions`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from data.conventions import category_name, split_sRT


@dataclass
class Detection:
    """A 9-DoF detection.

    Attributes:
        class_id: NOCS class id (1 bottle, 2 bowl, 4 can, 6 mug, ...).
        score: confidence in [0, 1].
        sRT: (4, 4) similarity, normalised canonical frame -> camera frame.
        scales: (3,) unit-norm box aspect ratio; metric extents are ``s * scales``.
        points: (n, 3) observed points of the instance, camera frame, metres.
        mask: (H, W) bool pixel mask of the instance (may be empty when unknown).
        handle_visible: for mugs, whether the handle is judged visible (None if unknown).
        instance_id: id within its frame (1-based), or the GT instance id for oracle input.
        info: free-form provenance (frame id, voting statistics, noise applied, ...).
    """

    class_id: int
    score: float
    sRT: np.ndarray
    scales: np.ndarray
    points: np.ndarray
    mask: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    handle_visible: bool | None = None
    instance_id: int = 0
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.sRT = np.asarray(self.sRT, dtype=np.float64)
        self.scales = np.asarray(self.scales, dtype=np.float64)
        self.points = np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        if self.sRT.shape != (4, 4) or self.scales.shape != (3,):
            raise ValueError(f"Detection: sRT must be 4x4 and scales 3, got {self.sRT.shape}, {self.scales.shape}")
        if not (np.isfinite(self.sRT).all() and np.isfinite(self.scales).all() and np.isfinite(self.score)):
            raise ValueError(f"Detection (class {self.class_id}): non-finite pose, scales or score")
        category_name(self.class_id)  # raises for an unknown class id

    @property
    def category(self) -> str:
        return category_name(self.class_id)

    @property
    def extents(self) -> np.ndarray:
        """(3,) metric box extents in the canonical axes, metres."""
        return split_sRT(self.sRT)[2] * self.scales

    @property
    def rigid_pose(self) -> np.ndarray:
        """4x4 rigid ``T_cam_from_canonical`` (metric canonical frame, box centre origin)."""
        R, t, _ = split_sRT(self.sRT)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        return T
