"""Per-image results: FrameResult validation, JSON round trips, guarded NOCS pickles."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data.conventions import make_sRT
from posenet.metrics import (
    FrameResult,
    load_results,
    read_nocs_pickle,
    read_results_json,
    write_frame_json,
    write_results_json,
)


def frame(m=3, k=4, seed=0, image_id=7) -> FrameResult:
    rng = np.random.default_rng(seed)
    rts = lambda n: np.array([make_sRT(Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix(), rng.normal(0, 0.2, 3) + [0, 0, 0.8], rng.uniform(0.1, 0.3)) for _ in range(n)]).reshape(n, 4, 4)  # noqa: E731
    sc = lambda n: (lambda a: a / np.linalg.norm(a, axis=1, keepdims=True))(rng.uniform(0.2, 1, (n, 3)))  # noqa: E731
    return FrameResult(
        gt_class_ids=rng.integers(1, 7, m),
        gt_RTs=rts(m),
        gt_scales=sc(m),
        gt_handle_visibility=rng.integers(0, 2, m),
        gt_bboxes=rng.integers(0, 480, (m, 4)).astype(float),
        pred_class_ids=rng.integers(1, 7, k),
        pred_scores=rng.uniform(0, 1, k),
        pred_RTs=rts(k),
        pred_scales=sc(k),
        image_id=image_id,
        image_path=f"real_test/scene_1/{image_id:04d}",
    )


def assert_frames_equal(a: FrameResult, b: FrameResult):
    da, db = a.to_nocs_dict(), b.to_nocs_dict()
    assert da.keys() == db.keys()
    for key in da:
        if isinstance(da[key], np.ndarray):
            assert da[key].shape == db[key].shape, key
            np.testing.assert_array_equal(da[key], db[key], err_msg=key)
        else:
            assert da[key] == db[key], key


def test_nocs_dict_round_trip_and_keys():
    f = frame()
    d = f.to_nocs_dict()
    assert set(d) == {
        "image_id", "image_path", "gt_class_ids", "gt_bboxes", "gt_RTs", "gt_scales", "gt_handle_visibility",
        "pred_class_ids", "pred_bboxes", "pred_scores", "pred_RTs", "pred_scales",
    }
    assert d["gt_RTs"].shape == (3, 4, 4) and d["pred_bboxes"].shape == (4, 4)
    assert_frames_equal(FrameResult.from_nocs_dict(d), f)


def test_json_round_trip_is_exact(tmp_path):
    frames = [frame(seed=1), frame(m=0, k=2, seed=2), frame(m=2, k=0, seed=3), frame(m=0, k=0, seed=4)]
    path = write_results_json(tmp_path / "results.json", frames)
    back = read_results_json(path)
    assert len(back) == 4
    for a, b in zip(frames, back, strict=True):
        assert_frames_equal(a, b)
    assert back[1].gt_RTs.shape == (0, 4, 4) and back[2].pred_scales.shape == (0, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]  # no temporary left over


def test_load_results_reads_folders_single_objects_and_wrapped_lists(tmp_path):
    for i in range(3):
        write_frame_json(tmp_path / "per_image" / f"results_{i:04d}.json", frame(seed=10 + i, image_id=i))
    (tmp_path / "wrapped.json").write_text(json.dumps({"frames": [frame(seed=20).to_json_dict()]}))
    frames = load_results([tmp_path / "per_image", tmp_path / "wrapped.json"])
    assert [f.image_id for f in frames] == [0, 1, 2, 7]
    assert "wrapped.json" in frames[-1].source


def test_pickles_need_explicit_trust(tmp_path):
    f = frame(seed=5)
    d = f.to_nocs_dict()
    d["gt_RTs"] = d["gt_RTs"].astype(np.float32).astype(np.float64)  # what NOCS pickles hold, roughly
    path = tmp_path / "results_real_test_scene_1_0000.pkl"
    with open(path, "wb") as fh:
        pickle.dump(d, fh)
    with pytest.raises(PermissionError, match="arbitrary code"):
        read_nocs_pickle(path)
    with pytest.raises(PermissionError, match="trust-pickle"):
        load_results(tmp_path)
    with pytest.raises(PermissionError, match="arbitrary code"):
        load_results([path])
    frames = load_results(tmp_path, trust_pickle=True)
    assert len(frames) == 1
    np.testing.assert_array_equal(frames[0].gt_RTs, d["gt_RTs"])
    np.testing.assert_array_equal(frames[0].pred_class_ids, f.pred_class_ids)


def test_bad_fields_name_the_file_and_the_field(tmp_path):
    d = frame(seed=6).to_json_dict()
    d["pred_RTs"][1][0][1] += 0.3  # shear
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"bad\.json.*pred_RTs\[1\].*scaled rotation"):
        load_results(path)
    d = frame(seed=6).to_json_dict()
    del d["gt_scales"]
    path.write_text(json.dumps([d]))
    with pytest.raises(ValueError, match=r"bad\.json\[0\].*missing.*gt_scales"):
        load_results(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_results(path)
    with pytest.raises(FileNotFoundError):
        load_results(tmp_path / "missing.json")
    with pytest.raises(FileNotFoundError, match="no result files"):
        (tmp_path / "empty").mkdir()
        load_results(tmp_path / "empty")


def test_frame_validation():
    good = frame(seed=7).to_nocs_dict()
    with pytest.raises(ValueError, match="number of detections"):
        FrameResult.from_nocs_dict({**good, "pred_scores": good["pred_scores"][:2]})
    with pytest.raises(ValueError, match="pred_scores.*non-finite"):
        FrameResult.from_nocs_dict({**good, "pred_scores": np.r_[good["pred_scores"][:3], np.nan]})
    with pytest.raises(ValueError, match="gt_class_ids.*integer"):
        FrameResult.from_nocs_dict({**good, "gt_class_ids": good["gt_class_ids"] + 0.5})
    with pytest.raises(ValueError, match="background"):
        FrameResult.from_nocs_dict({**good, "gt_class_ids": np.zeros(3, int)})
    mug = {**good, "gt_class_ids": np.array([6, 1, 2])}
    del mug["gt_handle_visibility"]
    with pytest.raises(ValueError, match="gt_handle_visibility.*mug"):
        FrameResult.from_nocs_dict(mug)
    no_mug = {**mug, "gt_class_ids": np.array([1, 2, 4])}
    np.testing.assert_array_equal(FrameResult.from_nocs_dict(no_mug).gt_handle_visibility, [1, 1, 1])
