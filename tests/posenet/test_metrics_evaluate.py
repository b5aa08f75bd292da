"""``python -m posenet evaluate``: files written, numbers equal to the functional core, errors."""

from __future__ import annotations

import csv
import json
import math
import pickle
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data.conventions import make_sRT
from posenet.__main__ import main
from posenet.metrics import (
    FrameResult,
    compute_pose_map_modes,
    reported_values,
    write_frame_json,
    write_results_json,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def make_frames(seed: int, n: int = 12) -> list[FrameResult]:
    """Noisy detections of random objects, some misses and false positives."""
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        m = int(rng.integers(1, 5))
        cls = rng.choice([1, 2, 4, 6], m)
        R = Rotation.random(m, random_state=int(rng.integers(1 << 30))).as_matrix()
        t = np.c_[rng.uniform(-0.3, 0.3, m), rng.uniform(-0.2, 0.2, m), rng.uniform(0.6, 1.0, m)]
        s = rng.uniform(0.1, 0.25, m)
        sc = rng.uniform(0.3, 1.0, (m, 3))
        sc /= np.linalg.norm(sc, axis=1, keepdims=True)
        gt = np.array([make_sRT(R[i], t[i], s[i]) for i in range(m)])
        keep = rng.random(m) > 0.2
        noise = Rotation.from_rotvec(rng.normal(0, math.radians(6), (m, 3))).as_matrix()
        pred = np.array([make_sRT(noise[i] @ R[i], t[i] + rng.normal(0, 0.02, 3), s[i] * rng.uniform(0.9, 1.1)) for i in range(m)])
        frames.append(
            FrameResult(
                gt_class_ids=cls,
                gt_RTs=gt,
                gt_scales=sc,
                gt_handle_visibility=rng.integers(0, 2, m),
                pred_class_ids=np.r_[cls[keep], rng.choice([1, 2, 4, 6], 1)],
                pred_scores=rng.uniform(0, 1, int(keep.sum()) + 1),
                pred_RTs=np.concatenate([pred[keep], gt[:1] @ make_sRT(np.eye(3), [0.2, 0, 0], 1.0)]),
                pred_scales=np.concatenate([sc[keep], sc[:1]]),
            )
        )
    return frames


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_evaluate_writes_tables_and_plots_matching_the_core(tmp_path, capsys):
    frames = make_frames(10, n=10)
    for i, f in enumerate(frames[:6]):
        write_frame_json(tmp_path / "per_image" / f"results_{i:04d}.json", f)
    write_results_json(tmp_path / "rest.json", frames[6:])
    out = tmp_path / "eval"
    assert main(["evaluate", str(tmp_path / "per_image"), str(tmp_path / "rest.json"), "--iou", "exact,nocs", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| iou mode |" in printed and "| exact |" in printed

    results = compute_pose_map_modes(frames, iou_modes=("exact", "nocs"))
    rows = read_csv(out / "summary.csv")
    assert [r["iou_mode"] for r in rows] == ["exact", "nocs"]
    for row in rows:
        for key, v in reported_values(results[row["iou_mode"]]).items():
            assert float(row[key]) == pytest.approx(v, abs=1e-15), (row["iou_mode"], key)
    md = (out / "summary.md").read_text()
    for label in ("IoU25", "IoU50", "IoU75", "5°2cm", "5°5cm", "10°2cm", "10°5cm", "10°10cm"):
        assert label in md
    assert f"{100 * reported_values(results['nocs'])['iou50']:.1f}" in md
    assert "## Per class, exact IoU" in md and "| mug |" in md

    per_class = read_csv(out / "per_class_exact.csv")
    assert [r["class"] for r in per_class] == ["bottle", "bowl", "can", "mug", "mean"]
    res = results["exact"]
    for r, c in zip(per_class[:-1], res.class_ids, strict=True):
        assert int(r["num_gt"]) == int(res.num_gt[res.class_ids.index(c)])
        assert float(r["iou50"]) == pytest.approx(res.iou_ap_at(0.5, c), abs=1e-15)
    curves = json.loads((out / "ap_curves_nocs.json").read_text())
    np.testing.assert_allclose(curves["mean_iou_ap"], results["nocs"].mean_iou_ap, atol=1e-15)

    for mode in ("exact", "nocs"):
        for name in ("iou_ap", "degree_ap", "shift_ap"):
            png = out / "plots" / f"{mode}_{name}.png"
            data = png.read_bytes()
            assert data[:8] == PNG_MAGIC and len(data) > 10_000, png
    leftovers = [p for p in out.rglob("*") if ".tmp" in p.name]
    assert leftovers == []


def test_classes_and_pose_rule_options(tmp_path):
    frames = make_frames(11, n=6)
    write_results_json(tmp_path / "r.json", frames)
    out = tmp_path / "eval"
    code = main(["evaluate", str(tmp_path / "r.json"), "--iou", "aabb", "--out", str(out), "--classes", "bottle,4", "--no-use-matches-for-pose"])
    assert code == 0
    assert [r["class"] for r in read_csv(out / "per_class_aabb.csv")] == ["bottle", "can", "mean"]
    res = compute_pose_map_modes(frames, iou_modes=("aabb",), class_ids=(1, 4), use_matches_for_pose=False)["aabb"]
    row = read_csv(out / "summary.csv")[0]
    assert float(row["10deg5cm"]) == pytest.approx(reported_values(res)["10deg5cm"], abs=1e-15)
    assert "among all detections" in (out / "summary.md").read_text()


def test_pickles_need_the_trust_flag(tmp_path, capsys):
    frames = make_frames(12, n=2)
    for i, f in enumerate(frames):
        with open(tmp_path / f"results_{i}.pkl", "wb") as fh:
            pickle.dump(f.to_nocs_dict(), fh)
    out = tmp_path / "eval"
    assert main(["evaluate", str(tmp_path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "arbitrary code" in err and "--trust-pickle" in err
    assert not out.exists()
    assert main(["evaluate", str(tmp_path), "--out", str(out), "--trust-pickle"]) == 0
    assert (out / "summary.csv").exists()


def test_bad_arguments_and_bad_files(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["evaluate", "x.json", "--iou", "exact,obb", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        main(["evaluate", "x.json", "--classes", "sofa", "--out", str(tmp_path)])
    bad = tmp_path / "bad.json"
    d = make_frames(13, n=1)[0].to_json_dict()
    d["gt_RTs"][0][0][0] = float("nan")
    bad.write_text(json.dumps(d))  # Python writes NaN, which json.load reads back
    assert main(["evaluate", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "bad.json" in capsys.readouterr().err


def no_ground_truth(frames: list[FrameResult]) -> list[FrameResult]:
    return [
        FrameResult(gt_class_ids=[], gt_RTs=[], gt_scales=[], pred_class_ids=f.pred_class_ids,
                    pred_scores=f.pred_scores, pred_RTs=f.pred_RTs, pred_scales=f.pred_scales)
        for f in frames
    ]


def test_nothing_to_evaluate_fails_and_names_the_results(tmp_path, capsys):
    out = tmp_path / "eval"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["evaluate", str(empty), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(empty) in err and "no result files" in err
    write_results_json(tmp_path / "no_frames" / "r.json", [])
    assert main(["evaluate", str(tmp_path / "no_frames"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "no_frames") in err and "no frames" in err
    for i, f in enumerate(no_ground_truth(make_frames(14, n=3))):
        write_frame_json(tmp_path / "no_gt" / f"results_{i:04d}.json", f)
    assert main(["evaluate", str(tmp_path / "no_gt"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"nothing to evaluate in {tmp_path / 'no_gt'}" in err and "no ground-truth object in 3 frame(s)" in err
    # Ground truth exists, but none of the classes asked for: also nothing to evaluate.
    write_results_json(tmp_path / "r.json", make_frames(15, n=4))
    assert main(["evaluate", str(tmp_path / "r.json"), "--classes", "laptop", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "r.json") in err and "evaluated classes (laptop)" in err
    assert not out.exists()  # no table of "-" written


def test_module_exits_nonzero_without_ground_truth(tmp_path):
    for i, f in enumerate(no_ground_truth(make_frames(16, n=2))):
        write_frame_json(tmp_path / "pred" / f"results_{i:04d}.json", f)
    proc = subprocess.run([sys.executable, "-m", "posenet", "evaluate", str(tmp_path / "pred"), "--out", str(tmp_path / "eval")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert str(tmp_path / "pred") in proc.stderr and "no ground-truth object" in proc.stderr
    assert not (tmp_path / "eval").exists()


def test_module_entry_point_runs():
    proc = subprocess.run([sys.executable, "-m", "posenet", "evaluate", "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "--trust-pickle" in proc.stdout
