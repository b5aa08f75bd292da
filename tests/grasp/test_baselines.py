"""The simple antipodal baseline (thesis 2.3.2): fusion helpers, view poses, the camera
mount, and end-to-end attempts with clean and SimKinect depth."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from data.conventions import UPRIGHT
from data.scene_spec import PlacedObject, SceneSpec
from grasp.baselines.antipodal_explore import first_per_cell, tcp_pose_for_camera, view_poses
from grasp.config import ExploreConfig


def test_first_per_cell_matches_a_naive_reference():
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.3, 0.4, (5000, 3))
    idx = first_per_cell(p, 0.02)
    seen: dict[tuple[int, int, int], int] = {}
    for k, q in enumerate(p):
        seen.setdefault(tuple(np.floor(q / 0.02).astype(int)), k)
    assert idx.tolist() == sorted(seen.values())
    assert first_per_cell(np.zeros((0, 3)), 0.01).shape == (0,)


def test_views_look_at_the_target_from_the_robot_side():
    cfg = ExploreConfig(n_views=3, view_distance=0.4, view_elevation_deg=55.0, view_azimuth_spread_deg=90.0)
    centre = np.array([0.1, 0.05, 0.06])
    base = np.array([-0.5, 0.0])
    poses = view_poses(centre, base, cfg)
    assert len(poses) == 3
    for T in poses:
        eye = T[:3, 3]
        assert np.linalg.norm(eye - centre) == pytest.approx(0.4)
        assert math.degrees(math.asin((eye[2] - centre[2]) / 0.4)) == pytest.approx(55.0)
        assert np.allclose(T[:3, 2], (centre - eye) / 0.4)  # optical axis at the target
    # the middle view is on the robot's side, the others 45 deg either way
    to_base = np.append(base - centre[:2], 0.0)
    horiz = [np.append((T[:3, 3] - centre)[:2], 0.0) for T in poses]
    angles = [math.degrees(math.atan2(np.cross(to_base, h)[2], np.dot(to_base, h))) for h in horiz]
    assert angles == pytest.approx([-45.0, 0.0, 45.0], abs=1e-6)
    with pytest.raises(ValueError, match="view_elevation_deg"):
        ExploreConfig(view_elevation_deg=0.0)


def test_tcp_pose_puts_the_gripper_camera_where_asked(small_db, small_scene):
    from grasp.planner import GraspPlanner
    from grasp.world import GraspWorld

    world = GraspWorld(small_scene, small_db)
    planner = GraspPlanner(world.robot.assets, base_pose=world.robot.base_pose)
    from data.conventions import rot_z

    T_view = view_poses(np.array([0.0, 0.0, 0.05]), np.array([-0.5, 0.0]), ExploreConfig(n_views=1))[0]
    solved = 0
    for roll in (0.0, math.pi, math.pi / 2, -math.pi / 2):  # as the baseline tries them
        T_cv = T_view.copy()
        T_cv[:3, :3] = T_cv[:3, :3] @ rot_z(roll)
        status, q = planner.ik(tcp_pose_for_camera(world, T_cv), world.robot.get_qpos())
        if status == "success":
            T_hand = planner.fk(q, "panda_hand")
            assert np.allclose(T_hand @ np.asarray(world.config.robot.gripper_camera_pose), T_cv, atol=2e-3)
            solved += 1
    assert solved >= 1


def _isolated(db, model_id: str) -> SceneSpec:
    model = db.get("can", model_id)
    T = np.eye(4)
    T[:3, :3] = UPRIGHT
    T[:3, 3] = (0.05, -0.03, model.extents[1] / 2 + 0.0005)
    return SceneSpec("lonely", objects=[PlacedObject.from_pose("can", model_id, T, instance_id=1)])


@pytest.mark.render
@pytest.mark.slow
def test_baseline_explores_fuses_and_grasps_an_isolated_can(small_db):
    from grasp.baselines.antipodal_explore import run_antipodal
    from grasp.config import GraspConfig

    spec = _isolated(small_db, "can-0001")
    cfg = GraspConfig()
    clean = run_antipodal(spec, small_db, 1, cfg)
    o = clean.outcome
    assert o.success, o.message
    assert o.method == "antipodal" and o.extra["explore"]["observations"] == 1 + cfg.explore.n_views
    assert o.extra["observed_target_points"] > 100
    phases = [n for n, _ in clean.commands.phases]
    assert phases[:2] == ["explore", "pregrasp"] and phases[-1] == "hold"

    # SimKinect depth: the same views give points off the true surface by millimetres
    import trimesh

    from grasp.baselines.antipodal_explore import explore
    from grasp.joint_commands import Executor
    from grasp.planner import GraspPlanner
    from grasp.world import GraspWorld

    mesh = small_db.get("can", "can-0001").visual_mesh()
    error = {}
    for noisy in (False, True):
        c = dataclasses.replace(cfg, explore=dataclasses.replace(cfg.explore, noisy_depth=noisy, n_views=1))
        world = GraspWorld(spec, small_db, c.world, render=True)
        planner = GraspPlanner(world.robot.assets, c.planner, base_pose=world.robot.base_pose)
        fuser, stats = explore(world, planner, Executor(world), 1, c.explore, [0, 1, 1])
        assert len(fuser.observations) == 2 and stats["views_planned"] == 1
        p, lab, eyes = fuser.points()
        T = world.object_pose(1)
        local = (p[lab == 1] - T[:3, 3]) @ T[:3, :3]
        error[noisy] = np.median(trimesh.proximity.closest_point(mesh, local[::7])[1])
        # every point remembers the camera that saw it (normals are oriented towards it)
        assert {tuple(e) for e in np.round(eyes, 6)} == {tuple(np.round(o.eye, 6)) for o in fuser.observations}
    assert error[False] < 1e-4 and 5e-4 < error[True] < 5e-3
