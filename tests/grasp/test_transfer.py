"""Twin methods: brute-force sampled scene clouds, target correspondence, the oracle on an
isolated can, replaying its joint trajectory, and the recon transfer."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import trimesh

from data.conventions import UPRIGHT, rot_z
from data.scene_spec import PlacedObject, SceneSpec
from grasp.joint_commands import replay
from grasp.success import NOT_IN_TWIN
from grasp.transfer import (
    match_target,
    object_surface,
    replay_in,
    run_oracle,
    run_recon,
    twin_planning_scene,
)
from grasp.world import GraspWorld


def upright(db, category: str, model_id: str, x: float, y: float, yaw: float = 0.0, instance_id: int = 1,
            **kw) -> PlacedObject:
    model = db.get(category, model_id)
    T = np.eye(4)
    T[:3, :3] = rot_z(yaw) @ UPRIGHT
    scale = kw.get("scale", 1.0) * np.asarray(kw.get("extents_scale", (1.0, 1.0, 1.0)))
    T[:3, 3] = (x, y, model.extents[1] * scale[1] / 2 + 0.0005)
    return PlacedObject.from_pose(category, model_id, T, instance_id=instance_id, **kw)


@pytest.fixture(scope="module")
def config():
    from grasp.config import GraspConfig

    return GraspConfig()


def test_object_surface_lies_on_the_placed_scaled_mesh(small_db):
    obj = upright(small_db, "mug", "mug-0001", 0.05, -0.02, yaw=0.7, extents_scale=(1.1, 0.9, 1.2), scale=0.95)
    model = small_db.get("mug", "mug-0001")
    p, n = object_surface(obj, model, 2000)
    mesh = model.visual_mesh()
    mesh.apply_scale(1.0)  # canonical metres
    mesh = trimesh.Trimesh(mesh.vertices * obj.mesh_scale, mesh.faces)
    mesh.apply_transform(obj.pose)
    closest, dist, tri = trimesh.proximity.closest_point(mesh, p)
    assert dist.max() < 1e-6
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    # normals of the non-uniformly scaled mesh: parallel to its face normals
    assert np.median(np.abs((n * mesh.face_normals[tri]).sum(1))) > 0.999


def test_planning_scene_labels_the_target_and_the_table(small_db, small_scene, config):
    target = small_scene.objects[2].instance_id
    scene = twin_planning_scene(small_scene, small_db, target, config.twin, config.antipodal)
    assert scene.target_id == target and scene.target_mask.sum() > 200
    ids = set(np.unique(scene.labels).tolist())
    assert ids == {0} | {o.instance_id for o in small_scene.objects}
    table = scene.labels == 0
    # (voxels shared with an object's bottom edge average in some of its points)
    flat = np.isclose(scene.points[table, 2], 0.0) & np.all(np.isclose(scene.normals[table], [0, 0, 1]), axis=1)
    assert flat.mean() > 0.95 and scene.points[table, 2].max() < 0.005
    # 5 mm voxels: no two points closer than a voxel's diagonal apart in the same voxel
    keys = np.floor(scene.points / 0.005).astype(int)
    assert len(np.unique(keys, axis=0)) == len(keys)
    # the target's points surround its centre
    c = small_scene.objects[2].pose[:3, 3]
    assert np.linalg.norm(scene.points[scene.target_mask].mean(0)[:2] - c[:2]) < 0.02
    assert scene.target_geometry.mesh_path is not None
    with pytest.raises(ValueError, match="instance id 42"):
        twin_planning_scene(small_scene, small_db, 42, config.twin, config.antipodal)


def test_target_matching_by_id_then_by_position(small_db):
    a = upright(small_db, "can", "can-0001", 0.0, 0.0, instance_id=1)
    b = upright(small_db, "mug", "mug-0001", 0.15, 0.0, instance_id=2)
    original = SceneSpec("s", objects=[a, b])
    same_ids = SceneSpec("t", objects=[dataclasses.replace(a, position=(0.01, 0.0, a.position[2])), b])
    assert match_target(original, same_ids, 1, 0.05) == (1, "instance_id", pytest.approx(0.01))
    # ids renumbered by the reconstruction: nearest centre
    swapped = SceneSpec("t", objects=[dataclasses.replace(b, instance_id=1),
                                      dataclasses.replace(a, instance_id=2, position=(0.0, 0.02, a.position[2]))])
    assert match_target(original, swapped, 1, 0.05) == (2, "nearest_centre", pytest.approx(0.02))
    # nothing near the target
    far = SceneSpec("t", objects=[dataclasses.replace(b, instance_id=3)])
    twin_id, how, d = match_target(original, far, 1, 0.05)
    assert twin_id is None and how == "none" and d == pytest.approx(0.15)


def test_recon_without_a_twin_object_fails_as_not_in_twin(small_db, config):
    a = upright(small_db, "can", "can-0001", 0.0, 0.0, instance_id=1)
    b = upright(small_db, "mug", "mug-0001", 0.15, 0.0, instance_id=2)
    result = run_recon(SceneSpec("s", objects=[a, b]), SceneSpec("t", objects=[b]), small_db, 1, config)
    assert result.outcome.reason == NOT_IN_TWIN and not result.outcome.success
    assert result.outcome.extra["match"]["by"] == "none" and len(result.commands) == 0


@pytest.mark.slow
def test_oracle_grasps_an_isolated_can_and_the_replay_reproduces_it(small_db, config):
    spec = SceneSpec("lonely_can", objects=[upright(small_db, "can", "can-0001", 0.05, 0.02, yaw=0.4)])
    result = run_oracle(spec, small_db, 1, config)
    o = result.outcome
    assert o.success, o.message
    assert o.reason is None and o.method == "oracle" and o.category == "can"
    assert o.measurement["target_rise_m"] > 0.15  # lifted 0.2 m with the hand
    assert o.grasp_width < 0.08 and o.n_candidates > 0 and o.n_tried >= 1
    phases = [n for n, _ in result.commands.phases]
    assert phases == ["pregrasp", "approach", "close", "lift", "hold"]
    assert o.sim_time_s == pytest.approx(len(result.commands) / 240)
    # replay in fresh identical worlds: the same outcome, the same final pose
    finals = []
    for _ in range(2):
        world = GraspWorld(spec, small_db, config.world)
        replay(world, result.commands)
        finals.append(world.object_pose(1))
        assert world.object_pose(1)[2, 3] - world.start_poses[1][2, 3] == pytest.approx(
            o.measurement["target_rise_m"], abs=1e-6)
    assert np.abs(finals[0] - finals[1]).max() < 1e-6
    again = replay_in(spec, small_db, 1, result.commands, config, "replay")
    assert again.success and again.measurement == o.measurement  # bit for bit


@pytest.mark.slow
def test_recon_plans_in_the_twin_and_replays_in_the_original(small_db, config):
    """The twin has the objects 3 mm off and renumbered: matched by position; the twin's
    commands, replayed in the original, still grasp the can."""
    can = upright(small_db, "can", "can-0002", 0.0, -0.05, instance_id=1)
    bowl = upright(small_db, "bowl", "bowl-0000", 0.05, 0.15, instance_id=2)
    original = SceneSpec("orig", objects=[can, bowl])
    shift = (0.003, -0.002, 0.0)
    twin = SceneSpec("orig", objects=[
        dataclasses.replace(bowl, instance_id=1, position=tuple(np.add(bowl.position, shift))),
        dataclasses.replace(can, instance_id=2, position=tuple(np.add(can.position, shift)))])
    result = run_recon(original, twin, small_db, 1, config)
    o = result.outcome
    assert o.extra["match"] == {"twin_id": 2, "by": "nearest_centre", "distance_m": pytest.approx(math.hypot(*shift[:2]))}
    assert o.twin["success"] and o.twin["target_id"] == 2 and o.twin["method"] == "recon-twin"
    assert o.success, o.message
    assert o.stage == "replay" and o.method == "recon" and o.target_id == 1
    assert "replay_s" in o.timings


def test_twin_grasps_are_searched_within_the_transfer_width(small_db, config, monkeypatch):
    """A reconstructed twin's grasp is searched with ``transfer.max_grasp_width`` as the
    sampler's widest grasp (the twin is millimetres off; the full opening lands a finger on
    the real rim); the oracle keeps the gripper's opening, and only recon's digest counts
    the section (cached attempts of the other methods keep their keys)."""
    import grasp.transfer as transfer
    from grasp.config import GraspConfig, TransferConfig

    assert config.antipodal.max_width == pytest.approx(0.08)
    narrowed = config.for_reconstructed_twin()
    assert narrowed.antipodal.max_width == pytest.approx(config.transfer.max_grasp_width) == pytest.approx(0.07)
    assert dataclasses.replace(narrowed, antipodal=config.antipodal) == config
    wide = dataclasses.replace(config, transfer=TransferConfig(max_grasp_width=0.1))
    assert wide.for_reconstructed_twin().antipodal.max_width == pytest.approx(0.08)  # never wider than the sampler's
    with pytest.raises(ValueError, match="max_grasp_width"):
        TransferConfig(max_grasp_width=0.0)
    assert GraspConfig().digest("oracle") == GraspConfig().digest("antipodal") == GraspConfig().digest()
    assert GraspConfig().digest("recon") != GraspConfig().digest()

    seen = {}

    def planned_with(spec, db, target_id, cfg, method, assets=None):
        seen[method] = cfg.antipodal.max_width
        raise RuntimeError("stop after the search settings")

    monkeypatch.setattr(transfer, "plan_and_execute_in", planned_with)
    can = upright(small_db, "can", "can-0002", 0.0, -0.05, instance_id=1)
    scene = SceneSpec("one-can", objects=[can])
    with pytest.raises(RuntimeError, match="stop after"):
        run_recon(scene, scene, small_db, 1, config)
    with pytest.raises(RuntimeError, match="stop after"):
        transfer.run_oracle(scene, small_db, 1, config)
    assert seen == {"recon-twin": pytest.approx(0.07), "oracle": pytest.approx(0.08)}


def test_a_twin_with_no_grasp_within_the_margin_is_searched_with_the_full_opening(small_db, config):
    """A can 76 mm across has no body grasp within the twin's 70 mm; what the narrowed
    search finds there (a pinch at its lid) fails in the twin. Rather than giving up, a
    fresh twin is searched with the full 80 mm opening, and the grasp across the body is
    planned, executed and replayed; without the fallback the attempt fails."""
    can = upright(small_db, "can", "can-0002", 0.0, -0.05, instance_id=1, scale=0.076 / 0.058254)
    scene = SceneSpec("wide-can", objects=[can])
    strict = dataclasses.replace(config, transfer=dataclasses.replace(config.transfer, full_width_fallback=False))
    o = run_recon(scene, scene, small_db, 1, strict).outcome
    assert not o.success and "full_width_after" not in o.extra
    o = run_recon(scene, scene, small_db, 1, config).outcome
    assert o.extra["full_width_after"] == "slipped", o.message
    assert config.transfer.max_grasp_width < o.grasp_width <= config.antipodal.max_width
    assert o.success, o.message
