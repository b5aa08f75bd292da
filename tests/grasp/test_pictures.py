"""Grasp pictures: a recorded trajectory replayed in a rendered world shows the lift, and
rendering does not change the physics the benchmark judged."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from data.conventions import UPRIGHT, rot_z
from data.scene_spec import PlacedObject, SceneSpec
from grasp.executor import replay
from grasp.pictures import outcome_frames, outcome_picture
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


def test_the_pictures_show_the_can_lifted(small_db, lonely_can, tmp_path):
    spec, config, commands = lonely_can
    shots = outcome_frames(spec, small_db, commands, config.world)
    assert set(shots) == {"start", "close", "end"}
    for img in shots.values():
        assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    # the scene changes between the pictures (arm in view, can raised)
    assert np.abs(shots["end"].astype(int) - shots["start"].astype(int)).mean() > 1.0
    dest = outcome_picture(spec, small_db, commands, tmp_path / "can.png", "lonely can: success", config.world)
    png = cv2.imread(str(dest))
    assert png.shape == (240 + 28, 3 * 320, 3)


def test_a_missing_camera_is_named(small_db, lonely_can):
    spec, config, commands = lonely_can
    with pytest.raises(ValueError, match="no camera 'wrist'"):
        outcome_frames(spec, small_db, commands, config.world, camera="wrist")
