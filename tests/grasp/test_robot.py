"""The Panda: cleaned assets, SAPIEN articulation vs MPlib kinematics, PD holding, TCP, cameras."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import sapien
import trimesh
from scipy.spatial.transform import Rotation

from grasp.gripper import PANDA_GRIPPER
from grasp.panda_assets import (
    SHIPPED_SRDF,
    TCP_LINK,
    PandaAssets,
    _collision_key,
    pybullet_panda_dir,
    srdf_collision_key,
)
from grasp.robot import ARM_JOINTS, FINGER_JOINTS, FINGER_LINKS, RobotConfig, load_panda


def physics_scene(timestep: float = 1 / 500) -> sapien.Scene:
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    scene.set_timestep(timestep)
    return scene


@pytest.fixture(scope="module")
def assets(tmp_path_factory) -> PandaAssets:
    # built under pytest's temporary folder: tests never write into the user's cache
    return PandaAssets.ensure(cache_root=tmp_path_factory.mktemp("robot"))


@pytest.fixture(scope="module")
def planner(assets):
    from grasp.planner import GraspPlanner

    return GraspPlanner(assets, base_pose=OFFSET_CONFIG.base_pose)


OFFSET_CONFIG = RobotConfig(base_xyz=(-0.5, 0.1, 0.02), base_yaw=0.3)


# ----------------------------------------------------------------------------- assets


def test_assets_build_is_idempotent_and_leaves_no_temporaries(tmp_path):
    first = PandaAssets.ensure(cache_root=tmp_path)
    stamp = first.urdf.stat().st_mtime_ns
    second = PandaAssets.ensure(cache_root=tmp_path)
    assert second == first
    assert first.urdf.stat().st_mtime_ns == stamp  # not rebuilt
    assert [p.name for p in tmp_path.iterdir()] == [first.root.name]  # no temporary folders
    assert first.urdf.is_absolute() and first.srdf.read_text() == SHIPPED_SRDF.read_text()


def test_shipped_srdf_matches_the_installed_pybullet_panda():
    # A pybullet update that changes the Panda's collision geometry must be noticed.
    assert srdf_collision_key(SHIPPED_SRDF) == _collision_key(pybullet_panda_dir())
    root = ET.parse(SHIPPED_SRDF).getroot()
    pairs = {frozenset((e.get("link1"), e.get("link2"))) for e in root.iter("disable_collisions")}
    assert frozenset(("panda_link7", "panda_hand")) in pairs  # adjacent
    assert frozenset(("panda_link0", "panda_hand")) not in pairs  # can collide: must be checked


def test_cleaned_urdf_has_convex_collision_meshes_and_a_tcp_link(assets):
    root = ET.parse(assets.urdf).getroot()
    links = {link.get("name"): link for link in root.iter("link")}
    assert TCP_LINK in links and "panda_grasptarget" not in links
    tcp_joint = next(j for j in root.iter("joint") if j.find("child").get("link") == TCP_LINK)
    assert tcp_joint.find("parent").get("link") == "panda_hand"
    assert np.allclose([float(v) for v in tcp_joint.find("origin").get("xyz").split()], [0, 0, 0.1034])
    n_meshes = 0
    for link in links.values():
        for col in link.iter("collision"):
            mesh = trimesh.load(assets.root / col.find("geometry/mesh").get("filename"), force="mesh")
            assert mesh.is_watertight and mesh.is_convex
            # no degenerate faces (what made MPlib reject the original link6 mesh)
            assert np.all(mesh.area_faces > 1e-12)
            n_meshes += 1
    assert n_meshes == 11


def test_inertias_are_physical(assets):
    scene = physics_scene()
    robot = load_panda(scene, assets=assets)
    for link in robot.articulation.links:
        if link.mass < 1e-3:
            continue  # frames without mass (link8, tcp)
        moments = np.asarray(link.inertia)
        # principal moments of a real body: positive, triangle inequality, and far below the
        # pybullet model's 0.1 kg m^2 placeholder for these sub-3 kg links
        a, b, c = moments
        assert np.all(moments > 0) and moments.max() < 0.05
        assert a + b >= c * 0.999 and b + c >= a * 0.999 and a + c >= b * 0.999


# ----------------------------------------------------------------------------- loading


def test_loads_in_a_physics_only_scene_with_fixed_base_and_drives(assets):
    scene = physics_scene()
    robot = load_panda(scene, assets=assets)
    assert [j.name for j in robot.articulation.active_joints] == list(ARM_JOINTS + FINGER_JOINTS)
    assert robot.articulation.links[0].joint.type == "fixed"
    assert np.allclose(robot.get_qpos(), RobotConfig().rest_qpos, atol=1e-6)
    for j in robot.arm_joints + robot.finger_joints:
        assert j.stiffness == pytest.approx(1e3) and j.damping == pytest.approx(1e2)
        assert j.force_limit == pytest.approx(100.0)
        assert j.friction == 0.0
    for j in robot.finger_joints:
        assert np.allclose(j.limits, [[0.0, 0.04]])
    for name in FINGER_LINKS:
        for shape in robot.links[name].collision_shapes:
            assert shape.physical_material.static_friction == pytest.approx(2.0)
            assert shape.physical_material.dynamic_friction == pytest.approx(2.0)
    # physics-only: no render components anywhere
    for link in robot.articulation.links:
        assert all("Render" not in type(c).__name__ for c in link.entity.components)
    assert robot.cameras == {}
    assert np.allclose(robot.link_pose("panda_link0"), RobotConfig().base_pose, atol=1e-6)


def test_bad_input_is_rejected(assets):
    with pytest.raises(ValueError, match="rest_qpos"):
        RobotConfig(rest_qpos=(0.0,) * 7)
    with pytest.raises(ValueError, match="finger"):
        RobotConfig(rest_qpos=(0.0,) * 7 + (0.05, 0.05))
    robot = load_panda(physics_scene(), assets=assets)
    with pytest.raises(ValueError, match="9 values"):
        robot.set_qpos(np.zeros(7))
    with pytest.raises(ValueError, match="no link"):
        robot.link_pose("panda_link9")


def test_sapien_and_mplib_kinematics_agree(planner, assets):
    """FK of hand, TCP, fingers and an arm link: SAPIEN (PhysX) vs MPlib's Pinocchio model.

    SAPIEN keeps poses and joint frames in float32; its rounding along the ten-link chain
    alone reaches ~1.6e-6 rad in orientation, so orientation is held to 5e-6 rad while
    positions meet 1e-6 m. A real mismatch (a joint axis, the TCP offset) is >= 1e-4.
    """
    scene = physics_scene()
    robot = load_panda(scene, config=OFFSET_CONFIG, assets=assets)
    rng = np.random.default_rng(7)
    limits = planner.planner.joint_limits
    worst_t = worst_r = 0.0
    for _ in range(50):
        robot.set_qpos(rng.uniform(limits[:, 0], limits[:, 1]))
        q = robot.get_qpos()  # as SAPIEN holds it (float32)
        for link in ("panda_hand", TCP_LINK, "panda_leftfinger", "panda_rightfinger", "panda_link4"):
            Ts, Tm = robot.link_pose(link), planner.fk(q, link)
            worst_t = max(worst_t, float(np.linalg.norm(Ts[:3, 3] - Tm[:3, 3])))
            worst_r = max(worst_r, Rotation.from_matrix(Ts[:3, :3].T @ Tm[:3, :3]).magnitude())
    assert worst_t < 1e-6
    assert worst_r < 5e-6


def test_tcp_is_the_measured_centre_of_the_finger_pads(assets):
    robot = load_panda(physics_scene(), assets=assets)
    for opening in (0.0, 0.02, 0.08):
        q = np.array(RobotConfig().rest_qpos)
        q[7:] = opening / 2
        robot.set_qpos(q)
        T = robot.tcp_pose()
        assert np.linalg.norm(robot.finger_pad_centre() - T[:3, 3]) < 2e-4
        # the pads are opening apart along the TCP's y axis
        left, right = (robot.link_pose(n)[:3, 3] for n in FINGER_LINKS)
        assert np.dot(left - right, T[:3, 1]) == pytest.approx(opening, abs=1e-5)
        assert robot.gripper_opening == pytest.approx(opening, abs=1e-6)
    # TCP axes: z from the hand towards the fingertips
    hand = robot.link_pose("panda_hand")
    assert np.allclose(T[:3, 3] - hand[:3, 3], 0.1034 * hand[:3, 2], atol=1e-6)


def test_gripper_boxes_contain_the_collision_meshes(assets):
    """The sampler's box model must be conservative w.r.t. the planner's meshes."""
    robot = load_panda(physics_scene(), assets=assets)
    root = ET.parse(assets.urdf).getroot()

    def hull_vertices_world(link_name: str) -> np.ndarray:
        link = root.find(f"link[@name='{link_name}']")
        col = link.find("collision")
        v = trimesh.load(assets.root / col.find("geometry/mesh").get("filename"), force="mesh").vertices
        origin = col.find("origin")
        if origin is not None:
            R = Rotation.from_euler("xyz", [float(a) for a in origin.get("rpy").split()]).as_matrix()
            v = v @ R.T + np.array([float(a) for a in origin.get("xyz").split()])
        T = robot.link_pose(link_name)
        return v @ T[:3, :3].T + T[:3, 3]

    for opening in (0.08, 0.03):
        q = np.array(RobotConfig().rest_qpos)
        q[7:] = opening / 2
        robot.set_qpos(q)
        T = robot.tcp_pose()

        def local(v: np.ndarray, T: np.ndarray = T) -> np.ndarray:
            return (v - T[:3, 3]) @ T[:3, :3]

        left, right, palm = PANDA_GRIPPER.solid_boxes(opening)
        # 0.2 mm: the hulls' pad faces bulge 0.13 mm past y = 0; the sampler grows the boxes
        # by AntipodalConfig.collision_margin (2 mm) anyway
        tol = 2e-4
        assert left.contains(local(hull_vertices_world("panda_leftfinger")), tol).all()
        assert right.contains(local(hull_vertices_world("panda_rightfinger")), tol).all()
        assert palm.contains(local(hull_vertices_world("panda_hand")), tol).all()
        # and the closing region is free of the hand: only fingers bound it
        region = PANDA_GRIPPER.closing_region(opening)
        assert not region.contains(local(hull_vertices_world("panda_hand")), -1e-4).any()


# ----------------------------------------------------------------------------- control


def _hold(robot, steps: int, compensate: bool) -> float:
    q0 = robot.get_qpos()
    for _ in range(steps):
        if compensate:
            robot.compensate_passive_forces()
        else:
            robot.articulation.set_qf(np.zeros(robot.dof, dtype=np.float32))  # qf persists in SAPIEN
        robot.scene.step()
    return float(np.abs(robot.get_qpos() - q0).max())


def test_pd_with_gravity_compensation_holds_the_rest_pose(assets):
    robot = load_panda(physics_scene(), assets=assets)
    drift = _hold(robot, 1000, compensate=True)  # 2 s
    assert drift < 1e-4
    assert np.linalg.norm(robot.get_qvel()) < 1e-3
    # without compensation the same PD gains sag under gravity: the test can fail
    robot.reset()
    assert _hold(robot, 1000, compensate=False) > 1e-2


def test_pd_tracks_a_new_target(assets):
    robot = load_panda(physics_scene(), assets=assets)
    target = np.array(RobotConfig().rest_qpos)
    target[:7] += np.array([0.3, -0.2, 0.2, 0.3, -0.3, 0.2, 0.4])
    robot.set_arm_target(target[:7])
    robot.close_gripper()
    robot.step(1000)
    q = robot.get_qpos()
    # with PhysX's default joint friction (0.05) joint 2 is still 3 mm off after 3 s
    assert np.abs(q[:7] - target[:7]).max() < 2e-4
    assert robot.gripper_opening < 1e-3


# ----------------------------------------------------------------------------- cameras


@pytest.mark.render
@pytest.mark.slow
def test_cameras_render_rgbd_and_segmentation(assets):
    from data.conventions import configure_cpu_vulkan

    configure_cpu_vulkan()
    cfg = RobotConfig()
    small = dict(width=160, height=120)
    import dataclasses

    cfg = dataclasses.replace(cfg, shoulder_camera=dataclasses.replace(cfg.shoulder_camera, **small),
                              gripper_camera=dataclasses.replace(cfg.gripper_camera, **small))
    scene = sapien.Scene()
    scene.set_ambient_light([0.6, 0.6, 0.6])
    builder = scene.create_actor_builder()
    builder.add_box_collision(half_size=[0.6, 0.5, 0.025])
    builder.add_box_visual(half_size=[0.6, 0.5, 0.025], material=[0.5, 0.4, 0.3])
    table = builder.build_static("table")
    table.set_pose(sapien.Pose([0, 0, -0.025]))
    robot = load_panda(scene, config=cfg, assets=assets)
    assert set(robot.cameras) == {"shoulder", "gripper"}
    for name, cam in robot.cameras.items():
        obs = cam.capture()
        assert obs.rgb.shape == (120, 160, 3) and obs.rgb.dtype == np.uint8
        assert obs.K[1, 1] == pytest.approx((60 / math.tan(cfg.shoulder_camera.fovy / 2)), rel=1e-4)
        assert np.allclose(obs.K, cam.config.K, rtol=1e-5)
        assert obs.K[0, 2] == pytest.approx(79.5) and obs.K[1, 2] == pytest.approx(59.5)
        on_table = obs.entity_ids == table.per_scene_id
        assert on_table.sum() > 100, name
        # back-projected table pixels lie on the table plane z = 0
        pts = obs.points_world()
        flat = on_table[obs.depth > 0]
        assert np.abs(pts[flat][:, 2]).max() < 1e-4, name
    # the gripper camera moves with the hand
    before = robot.cameras["gripper"].pose
    target = np.array(cfg.rest_qpos)
    target[0] += 0.3
    robot.set_qpos(target)
    after = robot.cameras["gripper"].pose
    hand = robot.link_pose("panda_hand")
    assert not np.allclose(before, after, atol=1e-3)
    assert np.allclose(np.linalg.inv(hand) @ after, np.asarray(cfg.gripper_camera_pose), atol=1e-5)
