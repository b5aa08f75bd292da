"""Umeyama similarity fits: exactness, the reflection fix, weights, degeneracy, RANSAC."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from data.umeyama import Similarity, umeyama, umeyama_batched, umeyama_ransac


def random_similarity(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    t = rng.normal(size=3)
    s = float(rng.uniform(0.05, 5.0))
    return R, t, s


def transform(R: np.ndarray, t: np.ndarray, s: float, p: np.ndarray) -> np.ndarray:
    return s * p @ R.T + t


def objective(R: np.ndarray, src: np.ndarray, dst: np.ndarray) -> float:
    """Least-squares cost for a fixed rotation with the optimal s and t (closed form)."""
    xs, ys = src - src.mean(0), dst - dst.mean(0)
    rx = xs @ R.T
    s = float((rx * ys).sum() / (rx * rx).sum())
    return float(((s * rx - ys) ** 2).sum())


@pytest.mark.parametrize("n", [3, 4, 50])
def test_recovers_random_similarity_exactly_numpy(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(20):
        R, t, s = random_similarity(rng)
        src = rng.normal(size=(n, 3))
        fit, res = umeyama(src, transform(R, t, s, src))
        assert isinstance(fit.R, np.ndarray) and isinstance(fit.s, float)
        np.testing.assert_allclose(fit.R, R, atol=1e-9)
        np.testing.assert_allclose(fit.t, t, atol=1e-9)
        assert abs(fit.s - s) < 1e-9
        assert res < 1e-9
        assert abs(np.linalg.det(fit.R) - 1.0) < 1e-12


@pytest.mark.parametrize("batch", [1, 2, 7])
def test_batched_matches_truth_and_single(batch: int) -> None:
    rng = np.random.default_rng(batch)
    Rs, ts, ss, srcs, dsts = [], [], [], [], []
    for _ in range(batch):
        R, t, s = random_similarity(rng)
        src = rng.normal(size=(30, 3))
        Rs.append(R), ts.append(t), ss.append(s), srcs.append(src)
        dsts.append(transform(R, t, s, src))
    fit = umeyama_batched(torch.tensor(np.stack(srcs)), torch.tensor(np.stack(dsts)))
    assert fit.transform.R.shape == (batch, 3, 3) and fit.transform.t.shape == (batch, 3)
    assert fit.transform.s.shape == (batch,) and fit.residual.shape == (batch,)
    assert bool(fit.valid.all())
    np.testing.assert_allclose(fit.transform.R.numpy(), np.stack(Rs), atol=1e-9)
    np.testing.assert_allclose(fit.transform.t.numpy(), np.stack(ts), atol=1e-9)
    np.testing.assert_allclose(fit.transform.s.numpy(), np.array(ss), atol=1e-9)
    one, _ = umeyama(torch.tensor(srcs[-1]), torch.tensor(dsts[-1]))
    assert isinstance(one.R, torch.Tensor)
    torch.testing.assert_close(one.R, fit.transform.R[-1])


def test_float32_accuracy() -> None:
    rng = np.random.default_rng(3)
    R, t, s = random_similarity(rng)
    src = rng.normal(size=(100, 3))
    dst = transform(R, t, s, src)
    fit, _ = umeyama(torch.tensor(src, dtype=torch.float32), torch.tensor(dst, dtype=torch.float32))
    assert fit.R.dtype == torch.float32
    np.testing.assert_allclose(fit.R.numpy(), R, atol=1e-5)
    assert abs(float(fit.s) - s) < 1e-5 * s


def test_reflected_target_gives_best_proper_rotation() -> None:
    rng = np.random.default_rng(5)
    src = rng.normal(size=(40, 3)) * np.array([3.0, 1.0, 0.3])
    R0, t0, s0 = random_similarity(rng)
    mirror = np.diag([1.0, 1.0, -1.0])
    dst = transform(R0 @ mirror, t0, s0, src)  # an improper "rotation": a mirrored copy
    fit, res = umeyama(src, dst)
    assert abs(np.linalg.det(fit.R) - 1.0) < 1e-12
    assert res > 1e-3  # a mirror image cannot be matched by a rotation
    # Oracle 1: scipy's Kabsch (which restricts to proper rotations) on the centred sets.
    R_ref, _ = Rotation.align_vectors(dst - dst.mean(0), src - src.mean(0))
    np.testing.assert_allclose(fit.R, R_ref.as_matrix(), atol=1e-9)
    # Oracle 2: no nearby rotation does better (local optimality over SO(3)).
    best = objective(fit.R, src, dst)
    for _ in range(200):
        dR = Rotation.from_rotvec(rng.normal(size=3) * 0.05).as_matrix()
        assert objective(dR @ fit.R, src, dst) >= best - 1e-12


def test_weights_equal_duplicated_points_and_ignore_zero_weight_outliers() -> None:
    rng = np.random.default_rng(11)
    src = rng.normal(size=(12, 3))
    R, t, s = random_similarity(rng)
    dst = transform(R, t, s, src) + rng.normal(scale=0.05, size=src.shape)
    w = rng.integers(1, 4, size=12).astype(float)
    fit_w, res_w = umeyama(src, dst, weights=w)
    rep = np.repeat(np.arange(12), w.astype(int))
    fit_d, res_d = umeyama(src[rep], dst[rep])
    np.testing.assert_allclose(fit_w.R, fit_d.R, atol=1e-12)
    np.testing.assert_allclose(fit_w.t, fit_d.t, atol=1e-12)
    assert abs(fit_w.s - fit_d.s) < 1e-12 and abs(res_w - res_d) < 1e-12

    clean = transform(R, t, s, src)
    bad = clean.copy()
    bad[:3] += 100.0
    w0 = np.ones(12)
    w0[:3] = 0.0
    fit0, res0 = umeyama(src, bad, weights=w0)
    np.testing.assert_allclose(fit0.R, R, atol=1e-9)
    assert res0 < 1e-9


def test_rigid_mode_keeps_unit_scale() -> None:
    rng = np.random.default_rng(2)
    R, t, _ = random_similarity(rng)
    src = rng.normal(size=(10, 3))
    fit, res = umeyama(src, transform(R, t, 1.0, src), with_scale=False)
    assert fit.s == 1.0 and res < 1e-9
    np.testing.assert_allclose(fit.R, R, atol=1e-9)


@pytest.mark.parametrize(
    "make_src",
    [
        lambda rng: rng.normal(size=(2, 3)),  # too few points
        lambda rng: np.repeat(rng.normal(size=(1, 3)), 6, axis=0),  # one distinct point
        lambda rng: np.concatenate([np.repeat(rng.normal(size=(1, 3)), 4, 0), rng.normal(size=(1, 3))]),  # two
        lambda rng: rng.normal(size=(1, 3)) + np.linspace(-1, 1, 8)[:, None] * rng.normal(size=(1, 3)),  # line
    ],
)
def test_degenerate_source_raises(make_src) -> None:
    rng = np.random.default_rng(0)
    src = make_src(rng)
    R, t, s = random_similarity(rng)
    with pytest.raises(ValueError, match="umeyama"):
        umeyama(src, transform(R, t, s, src))


def test_degenerate_target_and_nan_raise() -> None:
    rng = np.random.default_rng(1)
    src = rng.normal(size=(6, 3))
    with pytest.raises(ValueError, match="degenerate"):
        umeyama(src, np.zeros((6, 3)))
    bad = src.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        umeyama(src, bad)
    with pytest.raises(ValueError, match="weights"):
        umeyama(src, src, weights=-np.ones(6))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        umeyama(src[:, :2], src[:, :2])


def test_batched_valid_mask_flags_degenerate_problems_without_nan() -> None:
    rng = np.random.default_rng(4)
    good = rng.normal(size=(8, 3))
    line = np.linspace(0, 1, 8)[:, None] * np.array([[1.0, 2.0, 3.0]])
    nan = good.copy()
    nan[0, 0] = np.nan
    src = torch.tensor(np.stack([good, line, good, nan]))
    dst = src.clone()
    dst[2] = 0.0  # target collapsed to a point
    w = torch.ones(4, 8, dtype=torch.float64)
    fit = umeyama_batched(src, dst, w)
    assert fit.valid.tolist() == [True, False, False, False]
    for x in fit.transform + (fit.residual,):
        assert torch.isfinite(x).all()
    # A NaN point with zero weight is simply ignored.
    w[3, 0] = 0.0
    assert umeyama_batched(src, torch.nan_to_num(src), w).valid[3]


def test_similarity_matrix_and_apply_agree() -> None:
    rng = np.random.default_rng(9)
    R, t, s = random_similarity(rng)
    p = rng.normal(size=(5, 3))
    sim = Similarity(R, t, s)
    M = sim.matrix()
    np.testing.assert_allclose(M[:3, :3], s * R)
    np.testing.assert_allclose(sim.apply(p), p @ M[:3, :3].T + M[:3, 3])
    simt = Similarity(torch.tensor(R)[None], torch.tensor(t)[None], torch.tensor([s]))
    np.testing.assert_allclose(simt.matrix()[0].numpy(), M)
    np.testing.assert_allclose(simt.apply(torch.tensor(p)[None])[0].numpy(), sim.apply(p))


def test_ransac_robust_to_30_percent_outliers() -> None:
    rng = np.random.default_rng(7)
    n = 400
    # NOCS-like source: points of a box in the unit cube, target in metres.
    src = rng.uniform(-0.5, 0.5, size=(n, 3)) * np.array([0.6, 1.0, 0.4])
    R, t, s = random_similarity(rng)
    s = 0.15
    dst = transform(R, t, s, src) + rng.normal(scale=1e-4, size=(n, 3))
    out = rng.random(n) < 0.3
    dst[out] += rng.uniform(-0.3, 0.3, size=(int(out.sum()), 3)) + 0.1
    # Plain Umeyama is ruined by the outliers ...
    plain, _ = umeyama(src, dst)
    assert np.degrees(np.arccos(np.clip((np.trace(plain.R.T @ R) - 1) / 2, -1, 1))) > 2.0
    # ... RANSAC is not.
    res = umeyama_ransac(src, dst, generator=np.random.default_rng(0))
    ang = np.degrees(np.arccos(np.clip((np.trace(res.transform.R.T @ R) - 1) / 2, -1, 1)))
    assert ang < 0.1
    assert np.linalg.norm(res.transform.t - t) < 1e-3
    assert abs(res.transform.s - s) < 1e-3 * s
    # Every true inlier is found; the few outliers accepted lie within the threshold.
    assert res.inliers[~out].all()
    err = np.linalg.norm(transform(R, t, s, src) - dst, axis=1)
    assert (err[res.inliers & out] < res.threshold * 1.5).all()
    assert res.threshold == pytest.approx(0.1 * 2 * np.linalg.norm(src - src.mean(0), axis=1).max() * res.transform.s)


def test_ransac_is_deterministic_and_validates_input() -> None:
    rng = np.random.default_rng(8)
    src = rng.normal(size=(50, 3))
    dst = src * 2.0 + rng.normal(scale=0.2, size=(50, 3))
    a = umeyama_ransac(src, dst, generator=3)
    b = umeyama_ransac(src, dst, generator=3)
    np.testing.assert_array_equal(a.transform.R, b.transform.R)
    np.testing.assert_array_equal(a.inliers, b.inliers)
    with pytest.raises(ValueError, match="sample_size"):
        umeyama_ransac(src[:4], dst[:4])
    line = np.linspace(0, 1, 20)[:, None] * np.ones((1, 3))
    with pytest.raises(ValueError, match="degenerate"):
        umeyama_ransac(line, line)
    t = umeyama_ransac(torch.tensor(src), torch.tensor(dst), generator=3)
    assert isinstance(t.inliers, torch.Tensor)
    np.testing.assert_allclose(t.transform.R.numpy(), a.transform.R)
