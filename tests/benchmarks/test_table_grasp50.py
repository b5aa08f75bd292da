"""The 50-grasp-scene table reads every method's own figures, in both result schemas."""

from __future__ import annotations

import json

from benchmarks.harness import write_section
from benchmarks.table_grasp50 import collect


def test_rows_come_from_each_methods_figures_and_missing_ones_are_named(tmp_path):
    antipodal = ("## Grasp benchmark\n\n| category | attempts | success | rate |\n| --- | ---: | ---: | ---: |\n"
                 "| bottle | 4 | 3 | 75.0% |\n| mug | 6 | 6 | 100.0% |\n| **all** | 10 | 9 | **90.0%** |\n\n"
                 "Seconds per attempt: mean 5.50, median 5.00.\n")
    write_section(tmp_path / "grasp_antipodal_contact_patch.md", antipodal)
    cgn = {"attempts": 10, "success_rate": 70.0, "seconds_per_attempt": {"mean": 9.0, "median": 8.0},
           "by_category": {"bowl": {"attempts": 10, "success_rate": 70.0}}}
    write_section(tmp_path / "grasp_cgn.md", "## cgn\n", cgn)
    twin = {"rows": [{"twin": "planes", "label": "plane baseline", "views": "top-down", "segmentation": "ground truth",
                      "attempts": 10, "success_rate": 80.0, "per_category": {"can": 80.0}, "seconds_per_attempt": 2.0}]}
    (tmp_path / "twin_grasp_grasp50.json").write_text(json.dumps(twin))
    rows, missing = collect(tmp_path)
    by_source = {r["source"]: r for r in rows}
    assert set(missing) == {"grasp_oracle_contact_patch", "grasp_antipodal_contact_patch_noisy", "grasp_cgn_noisy",
                            "grasp_explore", "grasp_explore_noisy"}
    a = by_source["grasp_antipodal_contact_patch"]
    assert (a["attempts"], a["success_rate"], a["per_category"], a["seconds_per_attempt"]) == (
        10, 90.0, {"bottle": 75.0, "mug": 100.0}, 5.5)
    assert by_source["grasp_cgn"]["per_category"] == {"bowl": 70.0} and by_source["grasp_cgn"]["thesis"] == "74.81 %"
    p = by_source["twin_grasp_grasp50:planes"]
    assert p["input"] == "SimKinect depth, top-down view, ground-truth segmentation" and p["thesis"] == "65.01 %"
    # a variant rerun on its own replaces its row, in its place; the others stay
    (tmp_path / "twin_grasp_grasp50.json").write_text(json.dumps({"rows": [
        {**twin["rows"][0], "twin": "ffb6d+cover", "label": "twin", "segmentation": None, "success_rate": 70.0},
        twin["rows"][0]]}))
    (tmp_path / "twin_grasp_grasp50_topdown.json").write_text(json.dumps({"rows": [
        {**twin["rows"][0], "twin": "ffb6d+cover", "label": "twin", "segmentation": None, "success_rate": 75.0}]}))
    rows, _ = collect(tmp_path)
    twins = [r for r in rows if r["source"].startswith("twin_grasp_grasp50")]
    assert [(r["source"], r["success_rate"]) for r in twins] == [
        ("twin_grasp_grasp50_topdown:ffb6d+cover", 75.0), ("twin_grasp_grasp50:planes", 80.0)]
