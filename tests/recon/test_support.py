"""Table plane RANSAC and setting objects down on it."""

import math

import numpy as np
import pytest

from data.conventions import rot_x, upright_pose
from data.nocs_format import read_frame
from data.scene_spec import PlacedObject
from recon.support import (
    SupportConfig,
    TablePlane,
    background_points,
    fit_table_plane,
    lowest_point,
    rest_on_plane,
)


def tilted_plane_points(rng, n, tilt_deg, height, noise, outlier_fraction):
    n_in = int(n * (1 - outlier_fraction))
    xy = rng.uniform(-0.5, 0.5, (n_in, 2))
    normal = rot_x(math.radians(tilt_deg)) @ np.array([0.0, 0.0, 1.0])
    # Points on n . p = height (plane through (0, 0, height / n_z)), plus normal noise.
    z = (height - normal[0] * xy[:, 0] - normal[1] * xy[:, 1]) / normal[2]
    pts = np.c_[xy, z] + rng.normal(0, noise, (n_in, 1)) * normal
    junk = rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 0.3], (n - n_in, 3))
    return np.concatenate([pts, junk]), normal


def test_recovers_a_noisy_tilted_plane_with_outliers():
    rng = np.random.default_rng(0)
    pts, normal = tilted_plane_points(rng, 40000, tilt_deg=4.0, height=0.7, noise=0.002, outlier_fraction=0.3)
    plane = fit_table_plane(pts, SupportConfig(seed=1))
    angle = math.degrees(math.acos(min(1.0, float(plane.normal @ normal))))
    assert angle < 0.2
    assert plane.top_z == pytest.approx(0.7 / normal[2], abs=3e-4)
    assert plane.tilt_deg == pytest.approx(4.0, abs=0.2)
    assert 0.0015 < plane.rms_m < 0.0025


@pytest.mark.parametrize("view", ["0000", "0500"])
def test_table_plane_of_a_rendered_frame_within_1mm_and_1deg(recon_scene_dir, view):
    frame = read_frame(recon_scene_dir, view)
    pts = background_points(frame, "clean", exclude=frame.mask > 0)
    plane = fit_table_plane(pts)
    # The generated table top is z = 0 with normal +z.
    assert abs(plane.top_z) < 0.001
    assert plane.tilt_deg < 1.0
    assert plane.inliers > 0.5 * len(pts)  # the oblique view also sees the floor


def test_too_steep_or_too_few_points_are_errors():
    rng = np.random.default_rng(2)
    pts, _ = tilted_plane_points(rng, 5000, tilt_deg=30.0, height=0.0, noise=0.001, outlier_fraction=0.0)
    with pytest.raises(ValueError, match="deg from world"):
        fit_table_plane(pts)
    with pytest.raises(ValueError, match="valid scene points"):
        fit_table_plane(np.zeros((10, 3)))


def test_noisy_depth_gives_the_plane_within_2mm(recon_scene_dir):
    # SimKinect rounds depth to centimetres before its final noise: a millimetre-level
    # bias remains, hence the wider tolerance than for the clean render.
    frame = read_frame(recon_scene_dir, "0000")
    plane = fit_table_plane(background_points(frame, "noisy", exclude=frame.mask > 0))
    assert abs(plane.top_z) < 0.002
    assert plane.tilt_deg < 1.0


def test_frame_without_noisy_depth_or_pose_is_named(recon_scene_dir):
    frame = read_frame(recon_scene_dir, "0000")
    frame.depth_noisy = None
    with pytest.raises(ValueError, match="no noisy depth"):
        background_points(frame, "noisy")
    frame.camera_pose = None
    with pytest.raises(ValueError, match="camera_pose"):
        background_points(frame, "clean")


@pytest.mark.parametrize("tilt_deg", [0.0, 7.0])
def test_rest_on_plane_touches_with_the_lowest_hull_point(small_db, tilt_deg):
    m = small_db.models("mug")[0]
    T = upright_pose(0.05, 0.02, 0.3, 0.5)
    T[:3, :3] = rot_x(math.radians(tilt_deg)) @ T[:3, :3]
    obj = PlacedObject.from_pose("mug", m.model_id, T)
    plane = TablePlane(np.array([0.0, 0.0, 1.0]), -0.02)  # z = 0.02
    out = rest_on_plane(obj, m, plane, clearance=0.001)
    assert lowest_point(m, out)[2] == pytest.approx(0.021, abs=1e-9)
    assert out.position[:2] == obj.position[:2] and out.quaternion == obj.quaternion
    if tilt_deg == 0.0:
        # Upright: the centre sits above the table by the hulls' depth below it (canonical -y).
        bottom = min(float(p.vertices[:, 1].min()) for p in m.collision_meshes())
        assert out.position[2] == pytest.approx(0.021 - bottom, abs=1e-9)
