"""The demo report: stage totals, the reconstruction tables, headlines, missing pieces."""

from __future__ import annotations

import json
from pathlib import Path

from scripts.demo_report import at_a_glance, embedded, recon_tables, stage_table, write_report


def test_stage_total_is_the_sum_and_reused_stages_say_so():
    md = stage_table({"data": 100.4, "train": 600.2, "grasp": 9.0}, reused={"data"})
    assert "| data | 100 (earlier run) |" in md
    assert "| train | 600 |" in md
    assert md[-1] == "| **total** | **710** |"


def _recon_summary() -> dict:
    return {
        "summary": {
            "scenes": 1,
            "scene_chamfer_mm_mean": 12.34,
            "scene_chamfer_mm_median": 12.34,
            "unstable_scenes": 0,
            "simulated_scenes": 1,
            "empty_twins": 0,
            "failed_scenes": 0,
        },
        "scenes": [
            {
                "scene_id": "test_00000",
                "objects": 1,
                "objects_original": 2,
                "scene_chamfer_mm": 12.34,
                "unstable": False,
                "seconds": 3.0,
                "per_object": [
                    {"instance_id": 1, "category": "mug", "model_id": "mug-0001", "twin_model_id": "mug-0002",
                     "twin_category": "mug", "chamfer_mm": 4.56},
                    {"instance_id": 2, "category": "can", "model_id": "can-0001", "twin_model_id": None,
                     "chamfer_mm": None},
                ],
            }
        ],
    }


def test_recon_tables_row_per_scene_and_object():
    md = recon_tables(_recon_summary())
    assert "| test_00000 | 2 | 1 | 12.3 | no | 3.0 |" in md
    assert "| test_00000 | 1 | mug | mug-0001 | mug-0002 | mug | 4.6 |" in md
    assert "| test_00000 | 2 | can | can-0001 | (none) | – | – |" in md


def test_headlines_read_each_stage_and_name_what_is_missing(tmp_path: Path):
    (tmp_path / "eval" / "pred").mkdir(parents=True)
    (tmp_path / "eval" / "pred" / "summary.csv").write_text(
        "iou_mode,iou25,iou50,iou75,5deg2cm,5deg5cm,10deg2cm,10deg5cm,10deg10cm\n"
        "exact,0.5,0.25,0.0,0.0,0.1,0.1,0.125,0.2\n"
    )
    (tmp_path / "recon").mkdir()
    (tmp_path / "recon" / "summary.json").write_text(json.dumps(_recon_summary()))
    lines = at_a_glance(tmp_path)
    assert lines[0] == "- Pose mAP, predicted segmentation: exact IoU50 25.0 %, 10°5cm 12.5 %"
    assert lines[1] == "- Pose mAP, GT segmentation: missing"
    assert lines[2].startswith("- Twins: 1 scenes, scene Chamfer 12.3 mm")
    assert lines[3] == "- Grasps: missing"
    assert len(lines) == 4  # no baseline stage ran: no line for it

    (tmp_path / "baseline" / "grasp").mkdir(parents=True)
    (tmp_path / "baseline" / "grasp" / "summary.json").write_text(json.dumps({"n_success": 5, "n_attempts": 7}))
    assert at_a_glance(tmp_path)[4].endswith("(ground-truth segmentation, no network): 5 of 7")


def test_embedded_headings_go_down_two_levels():
    assert embedded("# A\ntext\n## B") == "### A\ntext\n#### B"


def test_report_is_written_when_every_stage_left_nothing(tmp_path: Path):
    path = write_report(tmp_path, tmp_path / "model.pt", tmp_path / "dataset", {"data": 1.0})
    text = path.read_text()
    assert "(missing)" in text and "frame picture failed" in text
    assert "| **total** | **1** |" in text


def test_shipped_model_sits_beside_the_demo_network(tmp_path: Path):
    """With a shipped stage, the headline and the side-by-side table read both networks' files."""
    from scripts.demo_report import shipped_vs_demo

    assert shipped_vs_demo(tmp_path) == []  # no shipped stage: no table
    header = "iou_mode,iou25,iou50,iou75,5deg2cm,5deg5cm,10deg2cm,10deg5cm,10deg10cm\n"
    for root, (iou50, deg) in ((tmp_path, (0.25, 0.1)), (tmp_path / "shipped", (0.75, 0.6))):
        (root / "eval" / "pred").mkdir(parents=True)
        (root / "eval" / "pred" / "summary.csv").write_text(
            header + f"exact,0.5,{iou50},0.0,0.0,0.1,0.1,{deg},0.2\nnocs,0.6,{iou50 + 0.1},0.0,0.0,0.1,0.1,{deg},0.2\n")
        (root / "grasp").mkdir()
        (root / "grasp" / "summary.json").write_text(json.dumps({"n_success": int(deg * 10), "n_attempts": 7}))
    (tmp_path / "shipped" / "recon").mkdir()
    (tmp_path / "shipped" / "recon" / "summary.json").write_text(json.dumps(_recon_summary()))
    table = shipped_vs_demo(tmp_path)
    assert table[2] == "| the demo's own (minutes of training, this run) | 25.0 | 10.0 | 35.0 | 10.0 | – | 1 of 7 |"
    assert table[3] == "| shipped (`models/`, trained on the 80 benchmark train scenes) | 75.0 | 60.0 | 85.0 | 60.0 | 12.3 | 6 of 7 |"
    glance = "\n".join(at_a_glance(tmp_path))
    assert "the shipped model, predicted segmentation: exact IoU50 75.0 %" in glance
    assert "Grasps through the shipped model's twin: 6 of 7" in glance
