"""Box model of the Franka Panda hand, in the tool-centre (TCP) frame.

The grasp sampler (:mod:`grasp.antipodal`) checks candidate poses against a point cloud
and the table with this model; the planner checks the real collision meshes instead, and
``tests/grasp/test_robot.py`` verifies that these boxes contain those meshes.

TCP frame (the frame of the ``panda_tcp`` link and of every grasp pose in this package):

* origin between the two finger pads, 0.1034 m from ``panda_hand`` along its z axis;
* **z** the approach direction (palm towards fingertips);
* **y** the closing axis (``panda_finger_joint1`` moves the left finger along +y);
* **x** = y x z, across the finger width.

The numbers were measured from ``pybullet_data/franka_panda/meshes/collision``
(``finger.obj``, ``hand.obj``): each finger is 0.021 m wide (x), 0.0264 m thick at its
base (y) and reaches 0.0538 m beyond the finger joint origin (0.0584 m above the hand
frame), so the fingertip lies 0.1122 m from ``panda_hand``; the flat pad is the last
0.018 m of the inner face (0.0944-0.1122 m from the hand frame, 0.0176 m wide), whose
centre 0.1033 m is the ManiSkill TCP offset 0.1034 m. The palm spans x +-0.0317,
y +-0.104, z -0.0259..0.066 m in the hand frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """Axis-aligned box ``lo <= p <= hi`` (3,) each, metres, in the TCP frame."""

    lo: np.ndarray
    hi: np.ndarray

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: which of ``points`` (N, 3) lie inside the box grown by ``margin``."""
        p = np.asarray(points)
        return np.all((p >= self.lo - margin) & (p <= self.hi + margin), axis=-1)

    @property
    def centre(self) -> np.ndarray:
        return (self.lo + self.hi) / 2.0

    @property
    def half_extents(self) -> np.ndarray:
        return (self.hi - self.lo) / 2.0

    def corners(self) -> np.ndarray:
        """(8, 3) corners."""
        signs = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)
        return self.lo + signs * (self.hi - self.lo)


@dataclass(frozen=True)
class GripperGeometry:
    """Dimensions (metres) of the parallel gripper in the TCP frame; defaults: Panda hand.

    ``max_opening`` is the distance between the finger pads when fully open.
    """

    max_opening: float = 0.08
    finger_width: float = 0.021
    finger_thickness: float = 0.0264
    finger_z_min: float = 0.0584 - 0.1034
    finger_z_max: float = 0.1122 - 0.1034
    pad_width: float = 0.0176
    pad_z_min: float = 0.0944 - 0.1034
    pad_z_max: float = 0.1122 - 0.1034
    palm_half_x: float = 0.0317
    palm_half_y: float = 0.104
    palm_z_min: float = -0.0259 - 0.1034
    palm_z_max: float = 0.066 - 0.1034

    def __post_init__(self) -> None:
        for name in ("max_opening", "finger_width", "finger_thickness", "pad_width",
                     "palm_half_x", "palm_half_y"):
            if not getattr(self, name) > 0:
                raise ValueError(f"GripperGeometry.{name} must be positive, got {getattr(self, name)!r}")
        if not self.finger_z_min < self.palm_z_max < self.finger_z_max:
            raise ValueError(
                "GripperGeometry: expected finger_z_min < palm_z_max < finger_z_max, got "
                f"{self.finger_z_min}, {self.palm_z_max}, {self.finger_z_max}"
            )
        if not self.palm_z_max <= self.pad_z_min < self.pad_z_max <= self.finger_z_max:
            raise ValueError("GripperGeometry: the pad must lie on the finger below the palm face")
        if self.pad_width > self.finger_width:
            raise ValueError("GripperGeometry: pad_width exceeds finger_width")

    # ------------------------------------------------------------------ solid parts

    def finger_boxes(self, opening: float | None = None) -> tuple[Box, Box]:
        """(left, right) finger boxes with the pads ``opening`` apart (default: fully open)."""
        half = (self.max_opening if opening is None else float(opening)) / 2.0
        hx = self.finger_width / 2.0
        left = Box(np.array([-hx, half, self.finger_z_min]),
                   np.array([hx, half + self.finger_thickness, self.finger_z_max]))
        right = Box(np.array([-hx, -half - self.finger_thickness, self.finger_z_min]),
                    np.array([hx, -half, self.finger_z_max]))
        return left, right

    def palm_box(self) -> Box:
        return Box(np.array([-self.palm_half_x, -self.palm_half_y, self.palm_z_min]),
                   np.array([self.palm_half_x, self.palm_half_y, self.palm_z_max]))

    def solid_boxes(self, opening: float | None = None) -> tuple[Box, Box, Box]:
        """(left finger, right finger, palm)."""
        return (*self.finger_boxes(opening), self.palm_box())

    # ------------------------------------------------------------------ free regions

    def closing_region(self, opening: float | None = None) -> Box:
        """The space the fingers sweep when closing: thesis Eq. 2.1's "between the fingers"."""
        half = (self.max_opening if opening is None else float(opening)) / 2.0
        hx = self.finger_width / 2.0
        return Box(np.array([-hx, -half, self.palm_z_max]), np.array([hx, half, self.finger_z_max]))

    def pad_region(self, opening: float | None = None) -> Box:
        """The part of the closing region the finger pads sweep (x, z of the pads)."""
        half = (self.max_opening if opening is None else float(opening)) / 2.0
        hx = self.pad_width / 2.0
        return Box(np.array([-hx, -half, self.pad_z_min]), np.array([hx, half, self.pad_z_max]))

    def bounding_radius(self, opening: float | None = None) -> float:
        """Largest distance from the TCP origin to any point of the solid parts."""
        return float(max(np.linalg.norm(b.corners(), axis=1).max() for b in self.solid_boxes(opening)))


PANDA_GRIPPER = GripperGeometry()
"""The Panda hand with the default TCP offset of :class:`grasp.robot.RobotConfig`."""
