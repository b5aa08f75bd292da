"""The refinement benchmark's fixture stays readable: a scene spec and a score per object."""

import json

from benchmarks.bench_refine import FIXTURE
from data.scene_spec import SceneSpec


def test_the_pileup_fixture_is_a_scene_with_a_score_for_every_object():
    doc = json.loads(FIXTURE.read_text())
    spec = SceneSpec.from_dict(doc["spec"])
    assert len(spec.objects) == 11
    assert {int(k) for k in doc["scores"]} == {o.instance_id for o in spec.objects}
    assert doc["object_db"] == {"seed": 1, "counts_scale": 0.1}
