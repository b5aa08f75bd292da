"""PoseMAP (torchmetrics): same numbers as the functional core, merging and a real 2-rank sync."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from data.conventions import make_sRT
from posenet.metrics import FrameResult, PoseMAP, compute_pose_map_modes, reported_values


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


def expected(frames, **kw):
    res = compute_pose_map_modes(frames, iou_modes=("exact", "nocs"), **kw)
    return {f"{mode}/{k}": v for mode, r in res.items() for k, v in reported_values(r).items()}


def assert_matches(out: dict, ref: dict):
    assert set(out) == set(ref)
    for key, v in ref.items():
        assert out[key].dtype == torch.float64
        assert float(out[key]) == pytest.approx(v, abs=1e-12), key


def test_compute_equals_functional_core_and_accumulates_over_updates():
    frames = make_frames(0)
    metric = PoseMAP(iou_modes=("exact", "nocs"))
    metric.update(frames[:5])
    metric.update([f.to_nocs_dict() for f in frames[5:9]])  # NOCS dicts work too
    for f in frames[9:]:
        metric.update(f)
    out = metric.compute()
    ref = expected(frames)
    assert_matches(out, ref)
    assert 0.0 < ref["exact/iou25"] < 1.0 and ref["exact/iou75"] != ref["nocs/iou75"]
    assert set(metric.results) == {"exact", "nocs"}
    assert metric.results["exact"].iou_ap.shape[1] == 101


def test_per_class_keys_and_options_reach_the_protocol():
    frames = make_frames(1)
    metric = PoseMAP(iou_modes=["exact"], class_ids=[1, 2, 4, 6], per_class=True, use_matches_for_pose=False)
    metric.update(frames)
    out = metric.compute()
    res = compute_pose_map_modes(frames, iou_modes=("exact",), class_ids=[1, 2, 4, 6], use_matches_for_pose=False)["exact"]
    for c, name in ((1, "bottle"), (2, "bowl"), (4, "can"), (6, "mug")):
        for k, v in reported_values(res, c).items():
            assert float(out[f"exact/{k}/{name}"]) == pytest.approx(v, abs=1e-12)


def test_merge_state_equals_one_metric_over_all_frames():
    frames = make_frames(2)
    a, b, empty = PoseMAP(), PoseMAP(), PoseMAP()
    a.update(frames[:7])
    b.update(frames[7:])
    a.merge_state(b)
    a.merge_state(empty)  # a rank that saw nothing
    assert_matches(a.compute(), expected(frames))


def test_reset_and_state_dtype_survive_device_and_precision_moves():
    metric = PoseMAP()
    metric.update(make_frames(3, n=2))
    metric.half()  # Lightning may cast modules; metric states must stay float64
    assert all(t.dtype == torch.float64 for t in metric.gt_rows)
    metric.reset()
    assert [t.numel() for t in metric.gt_rows] == [0] and metric.gt_rows[0].dtype == torch.float64
    frames = make_frames(4, n=3)
    metric.update(frames)
    assert_matches(metric.compute(), expected(frames))


def test_compute_without_ground_truth_warns_and_gives_nan():
    metric = PoseMAP()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = metric.compute()
    assert any("no ground-truth" in str(w.message) for w in caught)
    assert all(math.isnan(float(v)) for v in out.values())


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"iou_modes": "exact"}, "`iou_modes`"),
        ({"iou_modes": []}, "`iou_modes`"),
        ({"iou_modes": ["obb"]}, "`iou_modes`"),
        ({"class_ids": [0, 1]}, "`class_ids`"),
        ({"class_ids": "bottle"}, "`class_ids`"),
        ({"use_matches_for_pose": 1}, "`use_matches_for_pose`"),
        ({"per_class": "yes"}, "`per_class`"),
        ({"iou_pose_threshold": 0.123}, "`iou_pose_threshold`"),
        ({"iou_thresholds": [0.5, 0.25]}, "`iou_thresholds`"),
        ({"degree_thresholds": [1, 2, 3]}, "reported threshold 5"),
        ({"shift_thresholds": [5, 10]}, "reported threshold 2"),
    ],
)
def test_constructor_arguments_are_validated(kwargs, match):
    with pytest.raises(ValueError, match=rf"Expected .*{match}"):
        PoseMAP(**kwargs)


# --------------------------------------------------------------------------- real DDP


def _ddp_worker(rank: int, world: int, init_file: str, out_file: str) -> None:
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    try:
        frames = make_frames(5)
        outs = {}
        for split in ("interleaved", "one_rank_empty"):
            mine = frames[rank::world] if split == "interleaved" else (frames if rank == 0 else [])
            metric = PoseMAP(iou_modes=("exact", "nocs"))
            if mine:
                metric.update(mine)
            outs[split] = {k: float(v) for k, v in metric.compute().items()}  # gathers both ranks
        if rank == 0:
            torch.save(outs, out_file)
    finally:
        dist.destroy_process_group()


@pytest.mark.ddp
@pytest.mark.slow
def test_two_process_gloo_sync_equals_single_process(tmp_path):
    # Two real ranks: frames split between them, and all frames on rank 0 with rank 1 empty.
    import torch.multiprocessing as mp

    out_file = tmp_path / "out.pt"
    mp.spawn(_ddp_worker, args=(2, str(tmp_path / "init"), str(out_file)), nprocs=2, join=True)
    frames = make_frames(5)
    got = torch.load(out_file)
    for split, gathered in (("interleaved", frames[0::2] + frames[1::2]), ("one_rank_empty", frames)):
        for key, v in expected(gathered).items():
            assert got[split][key] == pytest.approx(v, abs=1e-12), (split, key)
