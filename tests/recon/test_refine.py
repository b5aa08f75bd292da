"""Refinement: a planted penetration and a tilt are removed; the fallbacks are bounded."""

import math
from dataclasses import replace

import numpy as np
import pytest

from data.conventions import rot_x, rot_z, tilt_deg, upright_pose
from data.scene_spec import PlacedObject, SceneSpec
from recon.collision import penetration_depth, pose_hulls
from recon.refine import RefineConfig, refine_scene, upright_rotation


def hulls(spec, db):
    return [pose_hulls(db.get(o.category, o.model_id), o) for o in spec.objects]


def max_penetration(spec, db):
    h = hulls(spec, db)
    return max((penetration_depth(h[i], h[j]) for i in range(len(h)) for j in range(i + 1, len(h))), default=0.0)


def planted(small_scene, small_db, depth_target=0.01):
    """small_scene with its first two objects pushed together until they overlap."""
    objs = list(small_scene.objects)
    a, b = objs[0], objs[1]
    d = np.array(b.position) - np.array(a.position)
    d[2] = 0
    d /= np.linalg.norm(d)
    for step in np.arange(0.002, 0.2, 0.002):
        moved = replace(b, position=tuple(np.array(b.position) - step * d))
        depth = penetration_depth(pose_hulls(small_db.get(a.category, a.model_id), a),
                                  pose_hulls(small_db.get(b.category, b.model_id), moved))
        if depth >= depth_target:
            objs[1] = moved
            return replace(small_scene, objects=objs), depth
    raise AssertionError("could not plant a penetration")


def test_refinement_removes_a_planted_penetration(small_scene, small_db):
    assert max_penetration(small_scene, small_db) == 0.0
    bad, depth = planted(small_scene, small_db)
    assert depth >= 0.01
    out, rep = refine_scene(bad, small_db, RefineConfig(clearance_m=0.001))
    assert rep.resolved and rep.remaining_penetrations == []
    assert max_penetration(out, small_db) == 0.0
    pair = {bad.objects[0].instance_id, bad.objects[1].instance_id}
    assert [{p["a"], p["b"]} for p in rep.initial_penetrations] == [pair]
    assert rep.stability is not None and not rep.stability["unstable"]
    for change in rep.objects:
        if change.instance_id in pair:
            # Moved apart in the table plane by about the penetration depth (plus the clearance).
            assert 0.2 * depth < change.in_plane_m < depth + 0.002
            assert change.pushes >= 1
        else:
            assert change.in_plane_m == 0.0 and change.pushes == 0
        assert change.scale_factor == 1.0 and not change.dropped
    moved = sum(c.in_plane_m for c in rep.objects if c.instance_id in pair)
    assert depth <= moved + 1e-6 <= depth / math.cos(math.radians(2.5)) + 0.0011 + 1e-6
    assert out.provenance["refinement"]["resolved"] is True


def test_a_pair_closer_than_the_clearance_is_pushed_to_it(small_scene, small_db, closer_than):
    # 3 mm apart: not touching, but closer than the 5 mm the scene sampler leaves (and than
    # 0.9 of it), so the grasp planner's lift check would find the pair in contact.
    close = closer_than(small_scene, small_db, 0.003)
    cfg = RefineConfig(clearance_m=0.005, too_close_fraction=0.9, verify=False)
    out, rep = refine_scene(close, small_db, cfg)
    h = hulls(out, small_db)
    assert penetration_depth(h[0], h[1], clearance=0.0045) == 0.0
    assert sum(c.pushes for c in rep.objects) >= 2
    # Counting only pairs closer than half the clearance, that pair was left where it was.
    out, rep = refine_scene(close, small_db, replace(cfg, too_close_fraction=0.5))
    assert all(c.pushes == 0 for c in rep.objects)
    h = hulls(out, small_db)
    assert penetration_depth(h[0], h[1], clearance=0.003) > 0


def test_a_close_pair_that_may_not_move_keeps_both_objects(small_scene, small_db, closer_than):
    close = closer_than(small_scene, small_db, 0.003)
    out, rep = refine_scene(close, small_db, RefineConfig(max_translation_m=0.0, min_scale=1.0, verify=False))
    assert len(out.objects) == len(close.objects) and not any(c.dropped for c in rep.objects)
    assert rep.remaining_penetrations == []  # not touching: only closer than the clearance


def test_tilted_objects_are_stood_up_and_set_down(small_db):
    m = small_db.models("bottle")[0]
    T = upright_pose(0.0, 0.0, 0.3, 0.4)
    T[:3, :3] = rot_x(math.radians(10)) @ T[:3, :3]
    spec = SceneSpec("tilted", objects=[PlacedObject.from_pose("bottle", m.model_id, T, instance_id=1)])
    out, rep = refine_scene(spec, small_db, RefineConfig(support_clearance_m=0.0005))
    o = out.objects[0]
    assert tilt_deg(o.pose[:3, :3]) < 1e-6
    assert rep.objects[0].tilt_correction_deg == pytest.approx(10.0, abs=1e-6)
    assert pose_hulls(m, o).min_z == pytest.approx(spec.table.top_z + 0.0005, abs=1e-9)
    assert not rep.stability["unstable"]


def test_upright_rotation_keeps_the_heading():
    R = rot_z(0.8) @ rot_x(math.pi / 2)  # upright, yaw 0.8
    tilted = rot_x(math.radians(12)) @ R
    up, angle = upright_rotation(tilted)
    assert angle == pytest.approx(12.0)
    np.testing.assert_allclose(up[:, 1], [0, 0, 1], atol=1e-12)
    # The heading (canonical x in the table plane) moves by less than the tilt.
    h0 = R[:2, 0] / np.linalg.norm(R[:2, 0])
    h1 = up[:2, 0] / np.linalg.norm(up[:2, 0])
    assert math.degrees(math.acos(np.clip(h0 @ h1, -1, 1))) < 12.0
    flipped, angle = upright_rotation(rot_x(math.pi) @ R)
    assert angle == pytest.approx(180.0)
    np.testing.assert_allclose(flipped[:, 1], [0, 0, 1], atol=1e-9)
    assert np.linalg.det(flipped) == pytest.approx(1.0)


def test_scale_reduction_when_objects_may_not_move(small_scene, small_db):
    bad, depth = planted(small_scene, small_db, depth_target=0.004)
    out, rep = refine_scene(bad, small_db, RefineConfig(max_translation_m=0.0, shrink_step=0.02, min_scale=0.8,
                                                        verify=False))
    assert rep.resolved and rep.shrink_rounds >= 1
    assert max_penetration(out, small_db) == 0.0
    shrunk = [c for c in rep.objects if c.scale_factor < 1.0]
    assert shrunk and all(c.scale_factor >= 0.8 - 1e-9 for c in shrunk)
    assert all(c.in_plane_m == 0.0 for c in rep.objects)


def test_an_inseparable_duplicate_is_dropped_not_left_inside(small_db):
    m = small_db.models("can")[0]
    a = PlacedObject.from_pose("can", m.model_id, upright_pose(0, 0, 0.1, 0), instance_id=1)
    b = PlacedObject.from_pose("can", m.model_id, upright_pose(0.002, 0, 0.1, 0), instance_id=2)
    spec = SceneSpec("dup", objects=[a, b])
    out, rep = refine_scene(spec, small_db, RefineConfig(max_translation_m=0.005, min_scale=0.95, verify=False),
                            scores={1: 0.9, 2: 0.4})
    assert [o.instance_id for o in out.objects] == [1]
    assert [c.dropped for c in rep.objects] == [False, True]
    assert rep.resolved


def test_a_spent_separation_budget_drops_the_lower_scoring_object(small_scene, small_db):
    bad, _ = planted(small_scene, small_db, depth_target=0.006)
    ids = [o.instance_id for o in bad.objects]
    scores = {ids[0]: 0.3, ids[1]: 0.8}
    # With a budget the pair is pushed apart and both stay ...
    out, rep = refine_scene(bad, small_db, RefineConfig(verify=False), scores=scores)
    assert rep.resolved and 0 < rep.separations <= RefineConfig().max_separations
    assert len(out.objects) == len(bad.objects)
    # ... without one nothing moves or shrinks, and the lower-scoring object goes.
    out, rep = refine_scene(bad, small_db, RefineConfig(max_separations=0, verify=False), scores=scores)
    assert rep.resolved and rep.separations == 0 and rep.shrink_rounds == 0
    assert ids[0] not in [o.instance_id for o in out.objects]
    assert all(c.in_plane_m == 0.0 and c.scale_factor == 1.0 for c in rep.objects)
    assert max_penetration(out, small_db) == 0.0


def test_config_bounds_are_checked():
    with pytest.raises(ValueError):
        RefineConfig(min_scale=0.0)
    with pytest.raises(ValueError):
        RefineConfig(max_iterations=0)
    with pytest.raises(ValueError):
        RefineConfig(max_separations=-1)
    with pytest.raises(ValueError, match="too_close_fraction"):
        RefineConfig(too_close_fraction=1.0)
