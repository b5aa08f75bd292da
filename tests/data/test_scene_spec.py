import json
import math

import numpy as np
import pytest

from data.conventions import upright_pose
from data.scene_spec import PlacedObject, SceneSpec, TableSpec


def test_round_trip_and_instance_ids(tmp_path):
    objs = [PlacedObject.from_pose("mug", "m0", upright_pose(0.1, 0.0, 0.05, 0.3)),
            PlacedObject.from_pose("can", "c3", upright_pose(-0.1, 0.1, 0.06, 2.0), scale=1.2)]
    spec = SceneSpec("s", TableSpec(size=(1.0, 0.8)), objs, seed=7, provenance={"by": "test"})
    assert [o.instance_id for o in spec.objects] == [1, 2]
    path = spec.save(tmp_path / "scene.json")
    back = SceneSpec.load(path)
    assert back.to_dict() == spec.to_dict()
    np.testing.assert_allclose(back.objects[0].pose, upright_pose(0.1, 0.0, 0.05, 0.3), atol=1e-12)
    assert back.objects[1].mesh_scale.tolist() == [1.2, 1.2, 1.2]
    assert not list(tmp_path.glob(".*tmp*"))  # atomic write left no temporary


def test_bad_input_is_named(tmp_path):
    with pytest.raises(ValueError, match="unknown category 'cup'"):
        PlacedObject("cup", "x", (0, 0, 0))
    with pytest.raises(ValueError, match="non-finite"):
        PlacedObject("mug", "x", (0, math.nan, 0))
    with pytest.raises(ValueError, match="scale must be positive"):
        PlacedObject("mug", "x", (0, 0, 0), scale=0)
    with pytest.raises(ValueError, match="duplicate instance ids"):
        SceneSpec("s", objects=[PlacedObject("mug", "a", (0, 0, 0), instance_id=1),
                                PlacedObject("mug", "b", (0, 0, 0), instance_id=1)])
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json: not valid JSON"):
        SceneSpec.load(bad)
    bad.write_text(json.dumps({"scene_id": "s", "colour": 1}))
    with pytest.raises(ValueError, match="unknown fields"):
        SceneSpec.load(bad)
    with pytest.raises(FileNotFoundError, match="missing.json"):
        SceneSpec.load(tmp_path / "missing.json")


def test_atomic_writes_have_ordinary_permissions(tmp_path):
    import os
    import stat

    from data.atomic import write_text_atomic

    p = write_text_atomic(tmp_path / "x.txt", "hello")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~mask
    assert p.read_text() == "hello"
