"""The plain-torch PointNet++ operations of the Contact-GraspNet baseline against naive
references written here (numpy, float64, one point at a time)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grasp.baselines.cgn import ops


def naive_fps(p: np.ndarray, n: int, start: int) -> list[int]:
    picked = [start]
    for _ in range(n - 1):
        d = np.min(((p[:, None, :] - p[None, picked, :]) ** 2).sum(-1), axis=1)
        picked.append(int(np.argmax(d)))
    return picked


def naive_ball_query(p: np.ndarray, c: np.ndarray, r: float, k: int) -> tuple[np.ndarray, np.ndarray]:
    """PointNet++'s CUDA ball query: scan the points in index order, keep the first k with
    squared distance strictly below r^2, pad with the first kept (0 if none)."""
    idx = np.zeros((len(c), k), dtype=np.int64)
    count = np.zeros(len(c), dtype=np.int64)
    for j, q in enumerate(c):
        hits = []
        for i, x in enumerate(p):
            if ((x - q) ** 2).sum() < r * r:
                hits.append(i)
                if len(hits) == k:
                    break
        count[j] = len(hits)
        if hits:
            idx[j] = hits + [hits[0]] * (k - len(hits))
    return idx, count


def test_fps_picks_the_farthest_point_from_those_picked_at_every_step():
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.2, 0.2, (400, 3))
    got = ops.farthest_point_sample(torch.tensor(p, dtype=torch.float32), 60, start=7).tolist()
    assert got[0] == 7 and len(set(got)) == 60
    # each pick is (to float32 rounding) at the largest distance from the picks before it
    for i in range(1, 60):
        d = np.min(((p[:, None] - p[None, got[:i]]) ** 2).sum(-1), axis=1)
        assert d[got[i]] == pytest.approx(d.max(), rel=1e-5)
    assert got == naive_fps(p, 60, 7)  # no near-ties in this cloud: the very same indices
    # a prefix of a sample is the sample of that size
    assert ops.farthest_point_sample(torch.tensor(p, dtype=torch.float32), 20, start=7).tolist() == got[:20]


def test_fps_takes_duplicates_only_after_every_distinct_point():
    p = torch.tensor([[0.0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0]])
    assert sorted(ops.farthest_point_sample(p, 3).tolist()) == [0, 1, 3]
    with pytest.raises(ValueError, match="n must be"):
        ops.farthest_point_sample(p, 6)
    with pytest.raises(ValueError, match="start"):
        ops.farthest_point_sample(p, 2, start=5)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        ops.farthest_point_sample(p[:, :2], 2)


@pytest.mark.parametrize("k", [1, 8, 64])
def test_ball_query_returns_the_first_k_within_the_radius_padded_with_the_first(k, monkeypatch):
    monkeypatch.setattr(ops, "_BLOCK", 97)  # several blocks, and centres dropping out between them
    rng = np.random.default_rng(1)
    p = rng.uniform(-0.1, 0.1, (700, 3))
    c = np.concatenate([p[rng.choice(700, 40, replace=False)], [[1.0, 1.0, 1.0]]])  # the last one sees nothing
    for r in (0.01, 0.03, 0.08):
        idx, count = ops.ball_query(torch.tensor(p), torch.tensor(c), r, k)
        ref_idx, ref_count = naive_ball_query(p, c, r, k)
        assert count.tolist() == ref_count.tolist(), r
        assert idx.tolist() == ref_idx.tolist(), r
    assert count[-1] == 0 and idx[-1].tolist() == [0] * k


def test_ball_query_radius_is_strict_and_several_radii_agree_with_one_at_a_time():
    p = torch.tensor([[0.0, 0, 0], [0.5, 0, 0], [0.25, 0, 0], [0, 0.75, 0]], dtype=torch.float64)
    c = torch.tensor([[0.0, 0, 0]], dtype=torch.float64)
    idx, count = ops.ball_query(p, c, 0.5, 4)  # the point at exactly 0.5 m is outside
    assert count.tolist() == [2] and idx.tolist() == [[0, 2, 0, 0]]
    rng = np.random.default_rng(2)
    q = torch.tensor(rng.uniform(-0.1, 0.1, (3000, 3)), dtype=torch.float32)
    centres = q[:300]
    together = ops.ball_query_radii(q, centres, (0.01, 0.02, 0.04), 16)
    for (i_all, n_all), r in zip(together, (0.01, 0.02, 0.04), strict=True):
        i_one, n_one = ops.ball_query(q, centres, r, 16)
        assert torch.equal(i_all, i_one) and torch.equal(n_all, n_one)
    with pytest.raises(ValueError, match="radii must be positive"):
        ops.ball_query(q, centres, 0.0, 4)


def test_knn_interpolation_weights_are_inverse_squared_distances():
    rng = np.random.default_rng(3)
    known = rng.uniform(-0.1, 0.1, (50, 3))
    feats = rng.normal(size=(50, 4))
    queries = rng.uniform(-0.1, 0.1, (30, 3))
    got = ops.knn_interpolate(torch.tensor(feats), torch.tensor(known), torch.tensor(queries), k=3).numpy()
    for q, row in zip(queries, got, strict=True):
        d2 = ((known - q) ** 2).sum(1)
        near = np.argsort(d2)[:3]
        w = 1.0 / d2[near]
        assert row == pytest.approx((feats[near] * w[:, None]).sum(0) / w.sum(), rel=1e-9, abs=1e-12)
    # a query on a known point takes that point's features (the 1e-16 clamp dominates)
    on = ops.knn_interpolate(torch.tensor(feats), torch.tensor(known), torch.tensor(known[[5, 9]]), k=3).numpy()
    assert on == pytest.approx(feats[[5, 9]], abs=1e-9)
    idx, d2 = ops.knn(torch.tensor(known), torch.tensor(known[:2]), 2)
    assert idx[:, 0].tolist() == [0, 1] and d2[:, 0].tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="features must be"):
        ops.knn_interpolate(torch.tensor(feats[:10]), torch.tensor(known), torch.tensor(queries))
