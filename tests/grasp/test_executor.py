"""Execution: interpolation to the physics rate, the recorded command sequence and its
replay, the gripper ramp, the approach sweep, candidate ranking, a grasp that knocks a
neighbour over."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from data.conventions import UPRIGHT
from data.scene_spec import PlacedObject, SceneSpec
from grasp.antipodal import AntipodalConfig, AntipodalSampler, GraspCandidate
from grasp.config import HOME_QPOS, ExecutionConfig, SuccessConfig
from grasp.grasp_search import holding, plan_grasp, sample_candidates
from grasp.gripper import PANDA_GRIPPER
from grasp.joint_commands import Executor, JointTrajectory, interpolate_to_steps, replay
from grasp.planner import STATUS_SUCCESS, GraspPlanner, Trajectory
from grasp.planning_scene import PlanningScene, TargetGeometry, foreign_between, sweep_collides
from grasp.success import (
    NEIGHBOUR_KNOCKED_OVER,
    GraspOutcome,
    judge,
    measure,
    measure_approach,
)
from grasp.world import GraspWorld

# ----------------------------------------------------------------------------- interpolation


def ramp_trajectory(n: int, dt: float) -> Trajectory:
    t = np.arange(n) * dt
    pos = np.outer(t, np.arange(1, 8) * 0.1)
    vel = np.tile(np.arange(1, 8) * 0.1, (n, 1))
    return Trajectory(pos, vel, dt, STATUS_SUCCESS)


def test_interpolation_with_matching_steps_returns_the_samples():
    traj = ramp_trajectory(11, 1 / 240)
    q, v = interpolate_to_steps(traj, 1 / 240)
    assert np.array_equal(q, traj.positions[1:]) and np.array_equal(v, traj.velocities[1:])


def test_interpolation_to_a_finer_rate_is_linear_and_ends_on_the_goal():
    traj = ramp_trajectory(11, 0.01)  # 0.1 s
    q, v = interpolate_to_steps(traj, 1 / 240)
    assert len(q) == math.ceil(0.1 * 240)  # 24 steps
    t = np.minimum(np.arange(1, 25) / 240, 0.1)
    assert np.allclose(q, np.outer(t, np.arange(1, 8) * 0.1), atol=1e-12)  # positions are linear in t
    assert np.allclose(q[-1], traj.positions[-1]) and np.allclose(v, traj.velocities[0])
    with pytest.raises(ValueError, match="status"):
        interpolate_to_steps(Trajectory.failure("ik_failed", "no", 0.01), 1 / 240)


# ----------------------------------------------------------------------------- recording


def test_joint_trajectory_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    jt = JointTrajectory(1 / 240, rng.normal(size=(50, 7)), rng.normal(size=(50, 7)), rng.uniform(-0.05, 0.04, 50),
                         [("pregrasp", 0), ("close", 20), ("hold", 40)])
    back = JointTrajectory.load(jt.save(tmp_path / "t.json"))
    assert np.array_equal(back.arm_targets, jt.arm_targets) and np.array_equal(back.finger_targets, jt.finger_targets)
    assert back.phases == jt.phases and back.timestep == jt.timestep
    assert jt.phase_slice("close") == slice(20, 40) and jt.phase_slice("hold") == slice(40, 50)
    assert jt.duration == pytest.approx(50 / 240)
    with pytest.raises(KeyError, match="lift"):
        jt.phase_slice("lift")
    with pytest.raises(ValueError, match="same length"):
        JointTrajectory(0.01, np.zeros((3, 7)), np.zeros((2, 7)), np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        JointTrajectory(0.01, np.full((1, 7), np.nan), np.zeros((1, 7)), np.zeros(1))
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match="bad.json"):
        JointTrajectory.load(tmp_path / "bad.json")


def test_executor_records_what_it_sends_and_replay_reproduces_it(small_db, small_scene):
    world = GraspWorld(small_scene, small_db)
    ex = Executor(world)
    q0 = np.asarray(HOME_QPOS[:7])
    ex.phase("move")
    ex.follow(Trajectory(np.linspace(q0, q0 + 0.3, 100), np.full((100, 7), 0.3 / (99 / 240)), 1 / 240, STATUS_SUCCESS))
    ex.phase("close")
    ex.close_gripper(speed=0.1, duration=0.5, squeeze_target=-0.05)
    ex.phase("hold")
    ex.hold(0.2)
    jt = ex.trajectory()
    assert len(jt) == ex.steps == 99 + 120 + 48 == world.step_count - world.config.settle_steps
    assert [n for n, _ in jt.phases] == ["move", "close", "hold"]
    # the ramp: 0.1 m/s from open (0.04 m) is 0.1/240 m per step, then the squeeze target
    f = jt.finger_targets[jt.phase_slice("close")]
    assert f[0] == pytest.approx(0.04 - 0.1 / 240, abs=1e-6) and np.allclose(np.diff(f[:90]), -0.1 / 240)
    # 0.04 / (0.1 / 240) = 96 steps (95 from the float32 open position 0.0399999)
    assert np.all(f[f < 0] == -0.05) and np.argmax(f < 0) in (95, 96)
    # replayed in a fresh identical world: the same state bit for bit
    other = GraspWorld(small_scene, small_db)
    replay(other, jt)
    assert np.array_equal(other.robot.get_qpos(), world.robot.get_qpos())
    for i in world.instance_ids:
        assert np.array_equal(other.object_pose(i), world.object_pose(i))
    assert world.robot.gripper_opening < 1e-3  # closed on nothing
    with pytest.raises(ValueError, match="replayed"):
        replay(other, dataclasses.replace(jt, timestep=0.01))


# ----------------------------------------------------------------------------- candidates


def _candidate(T: np.ndarray) -> GraspCandidate:
    return GraspCandidate(T, 0.05, -1.0, 10)


def test_points_of_another_object_between_the_fingers_are_seen():
    cand = _candidate(np.eye(4))
    assert foreign_between(cand, np.array([[0.0, 0.02, 0.0]]))  # between the pads
    assert not foreign_between(cand, np.array([[0.0, 0.06, 0.0]]))  # beyond the +y finger
    assert not foreign_between(cand, np.array([[0.0, 0.0, 0.03]]))  # beyond the fingertips
    assert not foreign_between(cand, np.zeros((0, 3)))


def test_sweep_check_sees_points_behind_the_fingers():
    T = np.eye(4)  # TCP at the origin, approach +z, closing y
    cand = _candidate(T)
    half = PANDA_GRIPPER.max_opening / 2
    far_back = np.array([[0.0, half + 0.01, -0.2]])  # 20 cm back, in line with the +y finger
    between = np.array([[0.0, 0.0, -0.01]])  # between the fingers, ahead of the palm
    beside = np.array([[0.1, half + 0.01, -0.2]])  # 10 cm to the side
    assert sweep_collides(cand, far_back, 0.2, 0.002)  # the hand passes through it
    assert not sweep_collides(cand, far_back, 0.05, 0.002)  # from a pre-grasp 5 cm back it does not
    assert not sweep_collides(cand, between, 0.2, 0.002)
    assert not sweep_collides(cand, beside, 0.2, 0.002)
    # just ahead of a fingertip: the finger sweeps into it only if it comes from behind it
    tip = np.array([[0.0, half + 0.01, PANDA_GRIPPER.finger_z_max + 0.001]])
    assert not sweep_collides(cand, tip, 0.2, 0.0) and sweep_collides(cand, tip, 0.2, 0.002)


def cylinder_scene(rng: np.random.Generator) -> PlanningScene:
    th, z = rng.uniform(0, 2 * np.pi, 6000), rng.uniform(0, 0.12, 6000)
    p = np.stack([0.03 * np.cos(th), 0.03 * np.sin(th), z], 1)
    n = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], 1)
    from grasp.antipodal import preprocess_cloud

    pts, nrm, lab = preprocess_cloud(p, normals=n, labels=np.ones(len(p), dtype=np.int64))
    from data.scene_spec import TableSpec

    return PlanningScene(pts, nrm, lab, 1, TableSpec(), TargetGeometry.box_around(pts))


def test_one_sampling_round_ranks_like_the_sampler():
    scene = cylinder_scene(np.random.default_rng(1))
    sampler = AntipodalSampler(AntipodalConfig(num_seeds=32))
    cfg = ExecutionConfig(sample_rounds=1, min_alignment=0.0)
    ours, rejections = sample_candidates(sampler, scene, cfg)
    theirs = sampler.sample(scene.points, scene.normals, scene.target_mask, 0.0)
    assert len(ours) == len(theirs) > 0 and rejections["rounds"] == 1
    for a, b in zip(ours, theirs, strict=True):
        assert np.array_equal(a.pose_world, b.pose_world) and a.cost == b.cost
    # more rounds only add candidates, and the alignment filter only removes them
    more, rej = sample_candidates(sampler, scene, dataclasses.replace(cfg, sample_rounds=3,
                                                                      min_valid_candidates=10**6))
    assert len(more) > len(ours) and rej["rounds"] == 3
    strict, rej = sample_candidates(sampler, scene, dataclasses.replace(cfg, min_alignment=0.99))
    assert len(strict) + rej["misaligned"] == len(ours)
    for c in strict:
        assert -c.cost_contact_patch >= 0.99 * c.n_contact_points


def test_box_geometry_and_config_validation():
    g = TargetGeometry.box_around(np.array([[0.0, 0.0, 0.0], [0.1, 0.02, 0.3]]))
    assert np.allclose(g.box_size, [0.1, 0.02, 0.3]) and np.allclose(g.T_world_object[:3, 3], [0.05, 0.01, 0.15])
    with pytest.raises(ValueError, match="exactly one"):
        TargetGeometry(np.eye(4))
    import trimesh

    pts = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.3, 0.2, 0.1]])
    vox = TargetGeometry.voxels_of(pts, 0.005)
    mesh = trimesh.load(vox.mesh_path, force="mesh", process=False)
    assert np.array_equal(vox.T_world_object, np.eye(4)) and len(mesh.faces) == 3 * 12
    assert np.allclose(mesh.bounds, [[-0.0025, -0.0025, -0.0025], [0.3025, 0.2025, 0.1025]])
    with pytest.raises(ValueError, match="close_target"):
        ExecutionConfig(close_target=0.5)
    with pytest.raises(ValueError, match="min_alignment"):
        ExecutionConfig(min_alignment=2.0)
    with pytest.raises(ValueError, match="sample_rounds"):
        ExecutionConfig(sample_rounds=0)


# ----------------------------------------------------------------------------- knocking a neighbour over


def _upright(db, category: str, model_id: str, x: float, y: float, instance_id: int) -> PlacedObject:
    model = db.get(category, model_id)
    T = np.eye(4)
    T[:3, :3] = UPRIGHT
    T[:3, 3] = (x, y, model.extents[1] / 2 + 0.0005)
    return PlacedObject.from_pose(category, model_id, T, instance_id=instance_id)


@pytest.mark.slow
def test_a_grasp_that_knocks_a_neighbour_over_fails(small_db):
    """Grasp and lift a can, then carry it sideways through a tall bottle: the can is held
    high and still, but the bottle falls, so the attempt fails."""
    from grasp.config import GraspConfig
    from grasp.transfer import twin_planning_scene

    cfg = GraspConfig()
    spec = SceneSpec("sweep", objects=[_upright(small_db, "can", "can-0001", 0.0, -0.1, 1),
                                       _upright(small_db, "bottle", "bottle-0002", 0.0, 0.1, 2)])
    world = GraspWorld(spec, small_db, cfg.world)
    scene = twin_planning_scene(world.current_spec(), small_db, 1, cfg.twin, cfg.antipodal)
    planner = GraspPlanner(world.robot.assets, cfg.planner, base_pose=world.robot.base_pose)
    scene.configure(planner)
    search = plan_grasp(planner, scene, world.robot.get_qpos(), AntipodalSampler(cfg.antipodal), cfg.execution)
    assert search.plan is not None, search.message
    ex = Executor(world)
    ex.follow(search.plan.pregrasp)
    ex.follow(search.plan.approach)
    ex.hold(0.2)
    approach = measure_approach(world, 1)
    ex.phase("close")
    ex.close_gripper(0.1, 0.8, -0.05)
    q, T = world.robot.get_qpos(), world.robot.tcp_pose()
    with holding(planner, scene, T, q, cfg.execution, world.object_pose(1)):
        lift = planner.plan_lift(q, height=0.12, ignore_clouds=["target"])
    assert lift.ok, lift.message
    ex.follow(lift)
    # carry it 0.28 m along +y at this height, straight through the bottle (no obstacles)
    for name in planner.cloud_names:
        planner.remove_point_cloud(name)
    q = world.robot.get_qpos()
    goal = planner.fk(q)
    goal[1, 3] += 0.28
    sweep = planner.plan_straight(goal, q)
    assert sweep.ok, sweep.message
    ex.follow(sweep)
    ex.hold(1.0 - cfg.success.velocity_window_s)
    before = world.object_pose(1)
    ex.hold(cfg.success.velocity_window_s)
    m = measure(world, 1, approach, before, cfg.success.velocity_window_s)
    assert m.target_rise_m > 0.1 and m.target_linear_speed < 0.1  # the can itself is held
    assert m.neighbour_tilts_deg[2] >= 18.0
    assert judge(m, SuccessConfig()) == (False, NEIGHBOUR_KNOCKED_OVER)
    outcome = GraspOutcome("sweep", 1, "can", "scripted").judge(m, SuccessConfig())
    assert outcome.knocked_over == [2] and not outcome.success
