"""Scene and per-object Chamfer distances, object pairing and the stability metric."""

import math
from dataclasses import replace

import numpy as np
import pytest

from data.conventions import rot_x, upright_pose
from data.scene_spec import PlacedObject, SceneSpec
from recon.metrics import (
    ChamferConfig,
    astray_objects,
    chamfer,
    crowding,
    evaluate_twin,
    object_surface_points,
    pair_objects,
    per_object_chamfer,
    placement_errors,
    scene_chamfer,
    stability,
)


def brute_chamfer(a, b):
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    return 0.5 * (d.min(1).mean() + d.min(0).mean())


def test_chamfer_matches_brute_force_and_is_not_squared():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(300, 3)), rng.normal(size=(200, 3)) + 0.3
    assert chamfer(a, b).value == pytest.approx(brute_chamfer(a, b), rel=1e-12)
    # A pure shift of a single point: the distance is the shift, in metres (not its square).
    assert chamfer(np.zeros((1, 3)), np.array([[0.003, 0, 0]])).value == pytest.approx(0.003)
    assert chamfer(np.zeros((1, 3)), np.array([[0.003, 0, 0]])).mm == pytest.approx(3.0)
    assert math.isinf(chamfer(a, np.zeros((0, 3))).value)
    assert chamfer(a, np.zeros((0, 3))).to_json()["chamfer_mm"] is None
    with pytest.raises(ValueError, match="non-finite"):
        chamfer(np.full((2, 3), np.nan), b)


def test_identical_scenes_have_zero_distance_and_a_shift_shows(small_scene, small_db):
    assert scene_chamfer(small_scene, small_scene, small_db).value == 0.0
    objs = list(small_scene.objects)
    objs[0] = replace(objs[0], position=tuple(np.array(objs[0].position) + [0.01, 0.0, 0.0]))
    shifted = replace(small_scene, objects=objs)
    per = per_object_chamfer(small_scene, shifted, small_db, by="instance")
    assert per[0]["chamfer_mm"] > 2.0
    assert all(p["chamfer_mm"] == 0.0 for p in per[1:])
    cd = scene_chamfer(small_scene, shifted, small_db).mm
    assert 0.0 < cd < per[0]["chamfer_mm"]


def test_placement_errors_of_a_moved_widened_turned_object(small_scene, small_db):
    from data.conventions import quat_wxyz_from_matrix, rot_z

    assert all(r["centre_error_mm"] == 0 and r["width_ratio"] == pytest.approx(1.0)
               and r["height_ratio"] == pytest.approx(1.0)
               for r in placement_errors(small_scene, small_scene, small_db, by="instance"))
    objs = list(small_scene.objects)
    k = next(i for i, o in enumerate(objs) if o.category == "mug")
    o = objs[k]
    R = rot_z(math.radians(30)) @ np.asarray(o.pose)[:3, :3]
    objs[k] = replace(o, position=(o.position[0] + 0.003, o.position[1] - 0.004, o.position[2]),
                      quaternion=tuple(quat_wxyz_from_matrix(R)), extents_scale=(1.0, 1.5, 1.0))
    recs = {r["instance_id"]: r for r in placement_errors(small_scene, replace(small_scene, objects=objs), small_db,
                                                          by="instance")}
    r = recs[o.instance_id]
    assert r["centre_error_mm"] == pytest.approx(5.0) and r["height_ratio"] == pytest.approx(1.5)
    assert r["handle_yaw_error_deg"] == pytest.approx(30.0, abs=1e-6)
    assert all(recs[i]["centre_error_mm"] == 0 for i in recs if i != o.instance_id)


def test_crowding_counts_objects_near_a_neighbour_and_astray_counts_spurious_ones(small_scene, small_db, closer_than):
    assert crowding(small_scene, small_db) == {"objects": len(small_scene.objects), "close_objects": 0}
    close = closer_than(small_scene, small_db, 0.003)
    assert crowding(close, small_db, gap_m=0.004)["close_objects"] == 2
    assert crowding(close, small_db, gap_m=0.001)["close_objects"] == 0
    assert astray_objects(small_scene, close) == 0
    objs = list(close.objects)
    far = replace(objs[0], position=(objs[0].position[0] + 0.5, objs[0].position[1], objs[0].position[2]),
                  instance_id=max(o.instance_id for o in objs) + 1)
    assert astray_objects(small_scene, replace(small_scene, objects=[*objs, far])) == 1
    assert astray_objects(replace(small_scene, objects=[]), small_scene) == len(small_scene.objects)


def test_surface_density_is_uniform_over_area(small_db):
    m = small_db.models("bowl")[0]
    cfg = ChamferConfig(points_per_m2=20000, max_points=4096)
    o = PlacedObject.from_pose("bowl", m.model_id, upright_pose(0, 0, 0.1, 0))
    big = replace(o, scale=1.4)
    n1, n2 = len(object_surface_points(o, m, cfg)), len(object_surface_points(big, m, cfg))
    assert n1 == pytest.approx(20000 * m.visual_mesh().area, abs=1)
    assert n2 == pytest.approx(n1 * 1.4 ** 2, rel=0.01)
    # Same object, same points: a prefix of the model's fixed samples.
    np.testing.assert_array_equal(object_surface_points(o, m, cfg), object_surface_points(o, m, cfg))


def test_pairing_by_instance_and_by_centre(small_scene, small_db):
    # Reorder and renumber the objects and jitter them by 1 cm: centre pairing still finds them.
    rng = np.random.default_rng(1)
    objs = []
    for k, o in enumerate(reversed(small_scene.objects)):
        objs.append(replace(o, instance_id=100 + k, position=tuple(np.array(o.position) + [*rng.uniform(-0.01, 0.01, 2), 0])))
    twin = SceneSpec("twin", objects=objs)
    pairs = dict(pair_objects(small_scene, twin, by="centre"))
    n = len(small_scene.objects)
    assert pairs == {o.instance_id: 100 + (n - 1 - k) for k, o in enumerate(small_scene.objects)}
    assert pair_objects(small_scene, twin, by="instance") == []
    far = SceneSpec("far", objects=[replace(o, position=(5.0, 5.0, 0.1)) for o in small_scene.objects[:1]])
    assert pair_objects(small_scene, far, by="centre") == []
    twin.provenance["detector"] = "oracle"
    assert pair_objects(small_scene, twin) == []  # auto -> by instance id
    unpaired = per_object_chamfer(small_scene, far, small_db, by="centre")
    assert all(p["twin_instance_id"] is None and p["chamfer_mm"] is None for p in unpaired)


def test_stability_metric_flags_a_fallen_object(small_scene, small_db):
    assert not stability(small_scene, small_db).unstable
    m = small_db.models("bottle")[0]
    T = upright_pose(0.3, 0.3, m.extents[1] / 2 + 0.02, 0.0)
    T[:3, :3] = rot_x(math.radians(35)) @ T[:3, :3]
    tipping = replace(small_scene, objects=[*small_scene.objects,
                                            PlacedObject.from_pose("bottle", m.model_id, T, instance_id=99)])
    s = stability(tipping, small_db)
    assert s.unstable and s.n_fallen >= 1 and s.max_tilt_deg >= 18.0
    empty = stability(SceneSpec("empty"), small_db)
    assert not empty.unstable and empty.n_fallen == 0


def test_evaluate_twin_bundles_everything(small_scene, small_db):
    m = evaluate_twin(small_scene, small_scene, small_db, simulate=False)
    assert m.scene.value == 0.0 and m.stability is None
    assert [o["instance_id"] for o in m.objects] == [o.instance_id for o in small_scene.objects]
    js = m.to_json()
    assert js["scene"]["chamfer_mm"] == 0.0
