"""Synthetic depth images of upright mugs seen by a camera 0.8 m above a table, looking
straight down, as SimKinect leaves them (for the free-space and rim-ring tests)."""

from __future__ import annotations

import math

import numpy as np

from data.conventions import MUG_CLASS_ID
from posenet.tabletop import Body

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
TABLE_Z = 0.8  # depth of the table (m)
N = np.array([0.0, 0.0, -1.0])  # table normal, toward the camera
TABLE = np.array([*N, TABLE_Z])  # (n, d): heights n . p + d
RADIUS, HEIGHT, REACH = 0.04, 0.09, 0.025
FLOOR = 0.01  # the inside bottom's height above the table (m)


def handle_dir(yaw_deg: float) -> np.ndarray:
    a = math.radians(yaw_deg)
    return np.array([math.cos(a), math.sin(a), 0.0])


def mugs_depth(mugs: list[tuple[tuple[float, float], float | None]], walls_seen: bool = False) -> np.ndarray:
    """Depth image (480, 640) of the table with upright mugs, each ``(axis_xy, yaw_deg)``:
    its axis at ``axis_xy`` (camera x, y on the table), its handle along ``yaw_deg`` (None:
    no handle). The rim (with SimKinect's band of dropped pixels round a depth edge) and the
    handle give no depth, as the sensor's edge filter leaves them seen from above; the inside
    bottom is seen ``FLOOR`` above the table. The walls give no depth either; with
    ``walls_seen``, the outer wall gives the depth where the ray meets it (a mug off the
    image's centre shows it on the side toward the centre), and the inner wall, steep to
    the ray, still none."""
    v, u = np.mgrid[0:480, 0:640].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    depth = np.full(u.shape, TABLE_Z)
    blocked = np.zeros(u.shape, dtype=bool)
    for axis_xy, yaw_deg in mugs:
        axis = np.array([*axis_xy])

        def radial(h: float, axis: np.ndarray = axis) -> np.ndarray:  # each pixel's ray at height h, from the axis
            return np.linalg.norm(rays[..., :2] * (TABLE_Z - h) - axis, axis=-1)

        if walls_seen:
            hit = np.zeros(u.shape, dtype=bool)
            from_inside = radial(HEIGHT) < RADIUS - 0.004
            for h in np.arange(HEIGHT, FLOOR, -0.001):  # from the rim down: the first wall the ray meets
                r = radial(h)
                wall = ~hit & (r <= RADIUS) & (r >= RADIUS - 0.004)
                depth[wall] = TABLE_Z - h
                blocked |= wall & from_inside  # the inner wall, steep to the ray, drops out
                hit |= wall
            blocked |= np.abs(radial(HEIGHT) - (RADIUS - 0.002)) <= 0.006  # the rim's band
        for h in np.linspace(0.0, HEIGHT, 19):  # the ray at each height above the table
            r = radial(h)
            if not walls_seen:
                blocked |= (r <= RADIUS + 0.004) & (r >= RADIUS - 0.008)  # rim and wall, with the edge band
            if yaw_deg is not None and 0.015 <= h <= 0.085:
                d = handle_dir(yaw_deg)[:2]
                xy = rays[..., :2] * (TABLE_Z - h) - axis
                along, across = xy @ d, xy @ np.array([-d[1], d[0]])
                blocked |= (along > RADIUS) & (along < RADIUS + REACH + 0.004) & (np.abs(across) < 0.009)
        inside = radial(FLOOR) < RADIUS - 0.004
        if walls_seen:
            inside &= ~hit
        depth[inside] = TABLE_Z - FLOOR
    depth[blocked] = 0.0
    return depth.astype(np.float32)


def mug_depth(axis_xy: tuple[float, float], yaw_deg: float | None) -> np.ndarray:
    """:func:`mugs_depth` of one mug."""
    return mugs_depth([(axis_xy, yaw_deg)])


def mug_body(axis_xy: tuple[float, float], x_dir: np.ndarray) -> Body:
    """The :class:`Body` of a mug at ``axis_xy`` whose x (handle side) is ``x_dir``."""
    x = x_dir / np.linalg.norm(x_dir)
    return Body(axis=np.array([axis_xy[0], axis_xy[1], TABLE_Z]), radius=RADIUS, reach=REACH,
                R=np.stack([x, N, np.cross(x, N)], axis=1), height=HEIGHT, class_id=MUG_CLASS_ID)
