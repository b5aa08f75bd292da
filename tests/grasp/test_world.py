"""The grasp world: spec + Panda, settled, physics-only by default, deterministic."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from data.physics import PhysicsConfig
from grasp.config import HOME_QPOS, WorldConfig
from grasp.joint_commands import apply_command
from grasp.robot import RobotConfig
from grasp.world import GraspWorld


def test_world_holds_the_scene_and_the_robot_at_home(small_db, small_scene):
    world = GraspWorld(small_scene, small_db)
    assert not world.render and world.robot.cameras == {}
    assert world.instance_ids == [o.instance_id for o in small_scene.objects]
    assert np.allclose(world.robot.get_qpos(), HOME_QPOS, atol=2e-3)
    assert np.allclose(world.robot.base_pose, world.config.robot.base_pose)
    # settled: every object within 1 mm of its spec pose, upright, and in its start pose
    for o in small_scene.objects:
        T = world.object_pose(o.instance_id)
        assert np.linalg.norm(T[:3, 3] - o.pose[:3, 3]) < 1e-3
        assert world.object_tilt_deg(o.instance_id) < 2.0
        assert np.array_equal(world.start_poses[o.instance_id], T)
    assert world.step_count == world.config.settle_steps == 60
    assert world.time == pytest.approx(0.25)
    # the hand is above every object (the home pose keeps out of the clutter)
    assert world.robot.tcp_pose()[2, 3] > 0.45
    with pytest.raises(KeyError, match="instance id 99"):
        world.object_pose(99)


def test_friction_and_timestep_come_from_the_config(small_db, small_scene):
    physics = PhysicsConfig(timestep=1 / 500, object_friction=(0.9, 0.8))
    world = GraspWorld(small_scene, small_db, WorldConfig(physics=physics, settle_s=0.0))
    assert world.scene.timestep == pytest.approx(1 / 500) and world.step_count == 0
    body = world.sim.body(small_scene.objects[0].instance_id)
    mat = body.collision_shapes[0].physical_material
    assert mat.static_friction == pytest.approx(0.9) and mat.dynamic_friction == pytest.approx(0.8)
    robot = WorldConfig().robot
    assert robot.gripper_force_limit == 40.0 and robot.joint_friction == 0.0


def _drive(world: GraspWorld, steps: int) -> None:
    q0 = np.asarray(HOME_QPOS[:7])
    for k in range(steps):
        target = q0 + np.array([0.4, 0.3, 0.0, 0.2, 0.0, -0.2, 0.3]) * min(k / 200, 1.0)
        apply_command(world, target, np.zeros(7), 0.04 - 0.04 * min(k / 100, 1.0))


def test_same_spec_same_simulation_bit_for_bit(small_db, small_scene):
    a, b = GraspWorld(small_scene, small_db), GraspWorld(small_scene, small_db)
    _drive(a, 300)
    _drive(b, 300)
    assert np.array_equal(a.robot.get_qpos(), b.robot.get_qpos())
    for i in a.instance_ids:
        assert np.array_equal(a.object_pose(i), b.object_pose(i))
    # and the motion did something
    assert np.abs(a.robot.get_qpos()[:7] - np.asarray(HOME_QPOS[:7])).max() > 0.2


def test_config_validation():
    with pytest.raises(ValueError, match="settle_s"):
        WorldConfig(settle_s=-1.0)
    cfg = WorldConfig(robot=dataclasses.replace(RobotConfig(), base_xyz=(-0.6, 0.1, 0.0)))
    assert np.allclose(cfg.robot.base_pose[:3, 3], (-0.6, 0.1, 0.0))


@pytest.mark.render
@pytest.mark.slow
def test_rendered_world_has_the_robot_cameras(small_db, small_scene):
    small = dict(width=160, height=120)
    r = WorldConfig().robot
    robot = dataclasses.replace(r, shoulder_camera=dataclasses.replace(r.shoulder_camera, **small),
                                gripper_camera=dataclasses.replace(r.gripper_camera, **small))
    world = GraspWorld(small_scene, small_db, WorldConfig(robot=robot), render=True)
    assert set(world.robot.cameras) == {"shoulder", "gripper"}
    obs = world.robot.cameras["shoulder"].capture()
    seen = {world.entity_instance_map().get(int(e)) for e in np.unique(obs.entity_ids)}
    # the shoulder camera looks at the table centre and sees most objects; the arm at home
    # stays out of its view (only the base's edge shows)
    assert len(seen & set(world.instance_ids)) >= len(world.instance_ids) - 2
    robot_pixels = np.isin(obs.entity_ids, list(world.robot_entity_ids())).mean()
    assert robot_pixels < 0.05
