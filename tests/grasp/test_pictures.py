"""Grasp pictures: a recorded trajectory replayed in a rendered world shows the lift, and
rendering does not change the physics the benchmark judged."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import grasp.pictures
from data.conventions import UPRIGHT, backproject, rot_z
from data.scene_spec import PlacedObject, SceneSpec
from grasp.joint_commands import replay
from grasp.pictures import outcome_frames, outcome_picture
from grasp.robot import RobotCamera
from grasp.transfer import run_oracle
from grasp.world import GraspWorld

pytestmark = [pytest.mark.render, pytest.mark.slow]


@pytest.fixture(scope="module")
def lonely_can(small_db):
    from grasp.benchmark import GraspConfig

    model = small_db.get("can", "can-0001")
    T = np.eye(4)
    T[:3, :3] = rot_z(0.4) @ UPRIGHT
    T[:3, 3] = (0.05, 0.02, model.extents[1] / 2 + 0.0005)
    spec = SceneSpec("lonely_can", objects=[PlacedObject.from_pose("can", "can-0001", T, instance_id=1)])
    config = GraspConfig()
    result = run_oracle(spec, small_db, 1, config)
    assert result.outcome.success, result.outcome.message
    return spec, config, result.commands


def test_rendering_does_not_change_the_replayed_physics(small_db, lonely_can):
    spec, config, commands = lonely_can
    finals = []
    for render in (False, True):
        world = GraspWorld(spec, small_db, config.world, render=render)
        replay(world, commands)
        finals.append(world.object_pose(1))
    assert np.abs(finals[0] - finals[1]).max() < 1e-6


def can_pixels(obs, world, instance_id: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(rows, world points) of the pixels where ``obs`` sees object ``instance_id``."""
    ids = [e for e, i in world.entity_instance_map().items() if i == instance_id]
    mask = np.isin(obs.entity_ids, ids) & (obs.depth > 0)
    rows = np.nonzero(mask)[0]
    pts = backproject(obs.depth, obs.K)[mask]
    return rows, pts @ obs.camera_pose[:3, :3].T + obs.camera_pose[:3, 3]


def test_the_pictures_show_the_can_lifted(small_db, lonely_can, tmp_path, monkeypatch):
    """The can itself is higher in the end picture: its own pixels (from the same captures'
    segmentation) sit higher in the image and their surface points at least the success
    rise above where they were in the start picture, and the world's can pose agrees."""
    spec, config, commands = lonely_can
    worlds, captures = [], []

    class RecordedWorld(GraspWorld):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            worlds.append(self)

    real_capture = RobotCamera.capture

    def recorded_capture(self, *args, **kwargs):
        captures.append(real_capture(self, *args, **kwargs))
        return captures[-1]

    monkeypatch.setattr(grasp.pictures, "GraspWorld", RecordedWorld)
    monkeypatch.setattr(RobotCamera, "capture", recorded_capture)
    shots = outcome_frames(spec, small_db, commands, config.world)
    monkeypatch.undo()
    assert set(shots) == {"start", "close", "end"} and len(worlds) == 1 and len(captures) == 3
    for img, obs in zip((shots["start"], shots["close"], shots["end"]), captures, strict=True):
        assert img.shape == (480, 640, 3) and img.dtype == np.uint8
        assert np.array_equal(img, obs.rgb)  # the segmentation below is that of these pictures
    (world,) = worlds
    (rows0, pts0), (rows1, pts1) = can_pixels(captures[0], world), can_pixels(captures[2], world)
    assert len(rows0) > 200 and len(rows1) > 200  # the can is in view before and after (not hidden by the hand)
    assert np.median(rows1) < np.median(rows0) - 20  # higher up in the picture
    rise = np.median(pts1[:, 2]) - np.median(pts0[:, 2])
    assert rise >= config.success.min_rise_m, rise
    assert world.object_pose(1)[2, 3] - spec.objects[0].pose[2, 3] >= config.success.min_rise_m
    dest = outcome_picture(spec, small_db, commands, tmp_path / "can.png", "lonely can: success", config.world)
    png = cv2.imread(str(dest))
    assert png.shape == (240 + 28, 3 * 320, 3)


def test_a_missing_camera_is_named(small_db, lonely_can):
    spec, config, commands = lonely_can
    with pytest.raises(ValueError, match="no camera 'wrist'"):
        outcome_frames(spec, small_db, commands, config.world, camera="wrist")
