import numpy as np
import pytest

from data.conventions import rot_x, upright_pose
from data.scene_spec import PlacedObject, SceneSpec
from data.sim import StabilityConfig, build_scene, check_stability


def single(small_db, category, pose, **kw):
    m = small_db.models(category=category)[0]
    return SceneSpec("one", objects=[PlacedObject.from_pose(category, m.model_id, pose, **kw)], object_db=small_db.id), m


@pytest.mark.parametrize("category", ["bottle", "bowl", "can", "mug"])
def test_every_category_stands_still_upright(small_db, category):
    m = small_db.models(category=category)[0]
    spec, _ = single(small_db, category, upright_pose(0.0, 0.0, m.extents[1] / 2 + 0.0005, 0.4))
    report = check_stability(spec, small_db)
    assert report.stable, report.to_json()
    assert report.objects[0].tilt_deg < 2.0
    assert report.objects[0].drift_m < 0.003


def test_a_lying_bottle_is_not_upright_and_a_tipped_one_falls(small_db):
    m = small_db.models(category="bottle")[0]
    # Tipped 30 degrees and dropped: it must end lying down, far beyond the 18 degree limit.
    T = upright_pose(0.0, 0.0, m.extents[1] / 2 + 0.02, 0.0)
    T[:3, :3] = rot_x(np.radians(30)) @ T[:3, :3]
    spec, _ = single(small_db, "bottle", T)
    report = check_stability(spec, small_db, StabilityConfig(duration_s=2.0))
    assert report.any_fallen and not report.stable
    assert report.objects[0].tilt_deg > 60


def test_sampled_scene_is_stable_and_deterministic(small_db, small_scene):
    assert 5 <= len(small_scene.objects) <= 7
    report = check_stability(small_scene, small_db)
    assert report.stable and report.max_drift_m <= 0.01
    from data.scenes import SamplerConfig, SceneSampler

    again = SceneSampler(small_db, SamplerConfig(min_objects=5, max_objects=7)).sample_set("test", 0, seed=0, models="all")
    assert again.to_dict() == small_scene.to_dict()


def test_mass_scales_with_volume(small_db):
    m = small_db.models(category="can")[0]
    spec, _ = single(small_db, "can", upright_pose(0, 0, 0.1, 0), scale=2.0)
    sim = build_scene(spec, small_db)
    assert sim.body(1).get_mass() == pytest.approx(m.mass * 8, rel=1e-3)


def test_unknown_model_is_named(small_db):
    spec = SceneSpec("bad", objects=[PlacedObject("mug", "no-such-mug", (0, 0, 0.05))])
    with pytest.raises(ValueError, match="no-such-mug"):
        build_scene(spec, small_db)
