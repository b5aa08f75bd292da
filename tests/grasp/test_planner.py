"""MPlib planning: reach / fail, determinism, straight lines, obstacles, attachment, tracking."""

from __future__ import annotations

import numpy as np
import pytest
import sapien
from scipy.spatial.transform import Rotation

from grasp.panda_assets import PandaAssets
from grasp.planner import (
    STATUS_IK_FAILED,
    STATUS_PLANNING_FAILED,
    STATUS_SUCCESS,
    GraspPlanner,
    PlannerConfig,
    Trajectory,
    resample_uniform,
    status_from_mplib,
)
from grasp.robot import RobotConfig, load_panda

REST = np.array(RobotConfig().rest_qpos)


@pytest.fixture(scope="module")
def assets(tmp_path_factory) -> PandaAssets:
    return PandaAssets.ensure(cache_root=tmp_path_factory.mktemp("robot"))


@pytest.fixture()
def planner(assets) -> GraspPlanner:
    return GraspPlanner(assets)


def side_grasp(x: float = 0.0, y: float = 0.0, z: float = 0.25) -> np.ndarray:
    """TCP pose approaching along world +x, closing along world y."""
    T = np.eye(4)
    T[:3, :3] = np.column_stack([[0, 0, -1], [0, 1, 0], [1, 0, 0]])
    T[:3, 3] = (x, y, z)
    return T


def top_grasp(x: float = 0.05, y: float = 0.1, z: float = 0.12, yaw: float = 0.4) -> np.ndarray:
    """TCP pose approaching straight down."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (x, y, z)
    return T


def pose_error(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation error rad)."""
    return float(np.linalg.norm(A[:3, 3] - B[:3, 3])), Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude()


def with_arm(q_full: np.ndarray, arm: np.ndarray) -> np.ndarray:
    q = q_full.copy()
    q[:7] = arm
    return q


def box_cloud(lo, hi, step: float = 0.005) -> np.ndarray:
    axes = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


# ----------------------------------------------------------------------------- basics


def test_plan_to_pose_reaches_a_reachable_pose(planner):
    goal = top_grasp()
    traj = planner.plan_to_pose(goal, REST)
    assert traj.status == STATUS_SUCCESS and traj.ok
    assert traj.positions.shape[1] == 7 and traj.velocities.shape == traj.positions.shape
    assert np.allclose(traj.positions[0], REST[:7], atol=1e-6)
    dp, dr = pose_error(planner.fk(with_arm(REST, traj.final)), goal)
    assert dp < 1e-3 and dr < np.radians(1.0)
    # time parameterisation: start and end at rest, limits respected, samples every time_step
    assert np.abs(traj.velocities[[0, -1]]).max() < 1e-6
    assert np.abs(traj.velocities).max() <= 1.0 + 1e-2
    assert traj.time_step == planner.config.time_step
    steps = np.abs(np.diff(traj.positions, axis=0)).max()
    assert steps <= 1.0 * traj.time_step * 1.05  # no jump larger than the velocity limit allows


def test_unreachable_pose_reports_ik_failure(planner):
    goal = top_grasp(x=1.5, y=0.0, z=0.3)  # 2.1 m from the base; the Panda reaches ~0.85 m
    traj = planner.plan_to_pose(goal, REST)
    assert traj.status == STATUS_IK_FAILED and not traj.ok
    assert traj.positions.shape == (0, 7)
    with pytest.raises(ValueError, match="no samples"):
        _ = traj.final
    # A straight line out of reach: planning failed, marked unreachable (the grasp search's
    # ik_failed), unlike a straight line that only collides (below).
    line = planner.plan_straight(goal, REST)
    assert line.status == STATUS_PLANNING_FAILED and line.unreachable and "IK failed" in line.message


def test_planning_is_deterministic(assets):
    a = GraspPlanner(assets).plan_to_pose(top_grasp(), REST)
    p = GraspPlanner(assets)
    p.plan_to_pose(top_grasp(x=-0.1), REST)  # a different call in between must not matter
    b = p.plan_to_pose(top_grasp(), REST)
    assert a.ok and np.array_equal(a.positions, b.positions)


def test_status_mapping_and_bad_input(planner):
    assert status_from_mplib("Success") == STATUS_SUCCESS
    assert status_from_mplib("IK Failed! Cannot find valid solution.") == STATUS_IK_FAILED
    assert status_from_mplib("RRTConnect Failed. Timeout") == STATUS_PLANNING_FAILED
    assert status_from_mplib("screw plan failed") == STATUS_PLANNING_FAILED
    with pytest.raises(ValueError, match="qpos"):
        planner.plan_to_pose(top_grasp(), REST[:7])
    bad = top_grasp()
    bad[:3, :3] *= 2.0
    with pytest.raises(ValueError, match="rotation"):
        planner.plan_to_pose(bad, REST)
    with pytest.raises(ValueError, match="point cloud"):
        planner.set_point_cloud(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="seed"):
        PlannerConfig(seed=0)


def test_resample_uniform_keeps_endpoints_and_spacing():
    times = np.linspace(0.0, 1.234, 17)
    pos = np.sin(times)[:, None] * np.array([[1.0, 2.0]])
    vel = np.cos(times)[:, None] * np.array([[1.0, 2.0]])
    p, v = resample_uniform(times, pos, vel, 0.1)
    assert len(p) == 14  # ceil(1.234 / 0.1) + 1
    assert np.allclose(p[0], pos[0]) and np.allclose(p[-1], pos[-1])
    # slowed by 1.3/1.234: the resampled curve is sin at the stretched times
    t = np.arange(14) * 0.1 * 1.234 / 1.3
    assert np.allclose(p[:, 0], np.sin(t), atol=1e-5)
    assert np.allclose(v[:, 0], np.cos(t) * 1.234 / 1.3, atol=1e-4)


# ----------------------------------------------------------------------------- grasp phases


def test_pregrasp_approach_and_lift(planner):
    grasp = top_grasp(z=0.10)
    pre = planner.pregrasp_pose(grasp)
    assert np.allclose(pre[:3, 3], grasp[:3, 3] - 0.2 * grasp[:3, 2]) and np.allclose(pre[:3, :3], grasp[:3, :3])
    assert pre[2, 3] == pytest.approx(0.30)  # top-down: 0.2 m above

    t1 = planner.plan_pregrasp(grasp, REST)
    assert t1.ok
    q_pre = with_arm(REST, t1.final)
    t2 = planner.plan_approach(grasp, q_pre)
    assert t2.ok
    # the approach is a straight TCP line from the pre-grasp to the grasp
    a, b = planner.fk(q_pre)[:3, 3], grasp[:3, 3]
    path = np.array([planner.fk(with_arm(REST, q))[:3, 3] for q in t2.positions])
    along = (path - a) @ (b - a) / np.dot(b - a, b - a)
    off_line = np.linalg.norm(path - (a + along[:, None] * (b - a)), axis=1)
    assert off_line.max() < 2e-3 and np.all(np.diff(along) > -1e-6)
    dp, dr = pose_error(planner.fk(with_arm(REST, t2.final)), grasp)
    assert dp < 1e-4 and dr < 1e-3
    # MPlib's own screw motion integrates the twist and ends millimetres away
    screw = planner.plan_screw(grasp, q_pre)
    assert screw.ok and pose_error(planner.fk(with_arm(REST, screw.final)), grasp)[0] > 5e-4

    q_grasp = with_arm(REST, t2.final)
    q_grasp[7:] = 0.02
    t3 = planner.plan_lift(q_grasp)
    assert t3.ok
    end = planner.fk(with_arm(q_grasp, t3.final))
    start = planner.fk(q_grasp)
    assert np.allclose(end[:3, 3] - start[:3, 3], [0, 0, 0.2], atol=2e-3)


def test_obstacle_cloud_blocks_ik_and_straight_lines(planner):
    # from the rest pose (TCP at (0, 0, 0.17)) sideways to y = 0.25, palm along x at the goal
    goal = top_grasp(x=0.0, y=0.25, z=0.17, yaw=np.pi / 2)
    assert planner.plan_straight(goal, REST).ok
    # a wall of points across the straight line, 6 cm above and below it
    wall = box_cloud([-0.12, 0.115, 0.11], [0.12, 0.135, 0.23])
    planner.set_point_cloud(wall, name="wall")
    assert planner.cloud_names == ("wall",)
    straight = planner.plan_straight(goal, REST)
    assert straight.status == STATUS_PLANNING_FAILED and "collision" in straight.message and not straight.unreachable
    around = planner.plan_to_pose(goal, REST)  # RRTConnect goes over the wall
    assert around.ok
    assert not any(planner.in_collision(with_arm(REST, q)) for q in around.positions)
    assert max(planner.fk(with_arm(REST, q))[2, 3] for q in around.positions) > 0.23
    # a goal inside an obstacle (wider than the open gripper): collision-aware IK finds nothing
    blob = box_cloud(goal[:3, 3] - 0.05, goal[:3, 3] + 0.05)
    planner.set_point_cloud(blob, name="blob")
    assert planner.plan_to_pose(goal, REST).status == STATUS_IK_FAILED
    with planner.without_clouds(["blob", "wall"]):
        assert planner.plan_straight(goal, REST).ok
    assert planner.plan_to_pose(goal, REST).status == STATUS_IK_FAILED  # restored
    planner.remove_point_cloud("blob")
    planner.remove_point_cloud("wall")
    assert planner.cloud_names == ()
    assert planner.plan_straight(goal, REST).ok


def test_clouds_are_converted_to_the_base_frame(assets):
    cfg = RobotConfig(base_xyz=(-0.55, 0.12, 0.0), base_yaw=0.35)
    planner = GraspPlanner(assets, base_pose=cfg.base_pose)
    goal = top_grasp(x=0.0, y=0.05, z=0.15)
    assert planner.plan_to_pose(goal, REST).ok
    planner.set_point_cloud(box_cloud(goal[:3, 3] - 0.03, goal[:3, 3] + 0.03))
    assert planner.plan_to_pose(goal, REST).status == STATUS_IK_FAILED
    # the same points placed in the default base frame would lie elsewhere: still reachable
    other = GraspPlanner(assets)
    T = np.linalg.inv(other.base_pose) @ cfg.base_pose
    moved = box_cloud(goal[:3, 3] - 0.03, goal[:3, 3] + 0.03) @ T[:3, :3].T + T[:3, 3]
    other.set_point_cloud(moved)
    assert other.plan_to_pose(goal, REST).ok


def test_attached_object_is_checked_during_the_lift(planner):
    grasp = top_grasp(x=0.0, y=0.0, z=0.15, yaw=0.0)  # TCP x along world x
    traj = planner.plan_to_pose(grasp, REST)
    assert traj.ok
    q = with_arm(REST, traj.final)
    q[7:] = 0.015
    # a 0.6 m bar held at its middle across the fingers, lying along world x; a plate
    # 8 cm above its far end, away from the hand
    plate = box_cloud([0.15, -0.06, 0.23], [0.30, 0.06, 0.24])
    planner.set_point_cloud(plate, name="plate")
    assert planner.plan_lift(q).ok  # the bare gripper passes
    planner.attach_box([0.6, 0.03, 0.03], np.eye(4), q)
    assert not planner.in_collision(q)  # the fingers holding it are allowed to touch it
    lift = planner.plan_lift(q)
    assert lift.status == STATUS_PLANNING_FAILED and "collision" in lift.message
    assert planner.plan_lift(q, height=0.03).ok  # stops short of the plate
    planner.detach()
    assert planner.plan_lift(q).ok


def test_table_box_obstacle(planner):
    low = top_grasp(z=0.005)  # fingertips 4 mm below the table top
    assert planner.plan_to_pose(low, REST).ok
    planner.set_table(top_z=0.0)
    assert not planner.in_collision(REST)  # the base stands on the table plane
    assert planner.plan_to_pose(low, REST).status == STATUS_IK_FAILED
    assert planner.plan_to_pose(top_grasp(z=0.02), REST).ok
    planner.remove_obstacle("table")
    assert planner.plan_to_pose(low, REST).ok
    with pytest.raises(ValueError, match="allowed link"):
        planner.set_box_obstacle("b", (0.1, 0.1, 0.1), np.eye(4), allowed_links=("table_leg",))


# ----------------------------------------------------------------------------- execution


def test_sapien_pd_tracks_a_planned_trajectory(assets, planner):
    """Feed the trajectory to the PD drives (position + velocity targets) at its time step."""
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    scene.set_timestep(1 / 500)
    robot = load_panda(scene, assets=assets)
    goal = top_grasp()
    traj = planner.plan_to_pose(goal, robot.get_qpos())
    assert traj.ok
    substeps = round(traj.time_step / scene.timestep)
    worst = 0.0
    for q, v in zip(traj.positions, traj.velocities, strict=True):
        robot.set_arm_target(q, v)
        robot.step(substeps)
        worst = max(worst, float(np.abs(robot.get_qpos()[:7] - q).max()))
    robot.step(250)
    assert worst < 0.05  # rad, while moving
    dp, dr = pose_error(robot.tcp_pose(), goal)
    assert dp < 2e-3 and dr < np.radians(1.0)


def test_trajectory_failure_constructor():
    t = Trajectory.failure(STATUS_PLANNING_FAILED, "why", 0.01)
    assert not t.ok and t.duration == 0.0 and t.message == "why"
