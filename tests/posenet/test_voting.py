"""Voting: mean shift, the box fit, and pose recovery from synthetic votes (GT + noise)."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from data.conventions import NOCS_CORNER_SIGNS, split_sRT
from posenet.network.synthetic import random_rotation, synthetic_box_batch
from posenet.voting import (
    DroppedInstance,
    VotedInstance,
    VotingConfig,
    cluster_centre_votes,
    fit_boxes_to_corners,
    mean_shift,
    vote_poses,
)


def rot_err_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def noisy_outputs(batch, noise: float, seed: int = 0, outlier_frac: float = 0.0, centre_outliers: bool = False):
    """Network-like outputs from the GT targets: confident logits, offsets + noise."""
    g = torch.Generator().manual_seed(seed)
    labels = batch["labels"]
    logits = torch.nn.functional.one_hot(labels, 7).permute(0, 2, 1).float() * 6.0
    ctr = batch["ctr_offsets"] + noise * torch.randn(batch["ctr_offsets"].shape, generator=g)
    kp = batch["kp_offsets"] + noise * torch.randn(batch["kp_offsets"].shape, generator=g)
    if outlier_frac > 0:
        out = torch.rand(labels.shape, generator=g) < outlier_frac
        kp[out] += 0.3 * torch.randn(int(out.sum()), 8, 3, generator=g)
        if centre_outliers:
            ctr[out] += 0.3 * torch.randn(int(out.sum()), 3, generator=g)
    return {"seg_logits": logits, "ctr_offsets": ctr, "kp_offsets": kp}


def match_errors(det: VotedInstance, batch, b: int) -> tuple[float, float, float, int]:
    """(rotation deg, translation m, max metric extent error m, GT index) to the nearest GT."""
    R, t, s = split_sRT(det.sRT)
    best = None
    for m in range(batch["gt_class_ids"].shape[1]):
        if int(batch["gt_class_ids"][b, m]) == 0:
            continue
        Rg, tg, sg = split_sRT(batch["gt_sRT"][b, m].double().numpy())
        dt = float(np.linalg.norm(t - tg))
        if best is None or dt < best[1]:
            ext_err = float(np.abs(s * det.scales - sg * batch["gt_scales"][b, m].double().numpy()).max())
            best = (rot_err_deg(R, Rg), dt, ext_err, m)
    return best


def slow_mean_shift(seed: np.ndarray, pts: np.ndarray, h: float, iters: int = 200) -> np.ndarray:
    x = seed.copy()
    for _ in range(iters):
        w = np.exp(-((pts - x) ** 2).sum(1) / (2 * h * h))
        x = (w[:, None] * pts).sum(0) / w.sum()
    return x


def test_mean_shift_matches_reference_and_finds_modes() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal([0.1, 0.0, 1.0], 0.01, size=(200, 3))
    b = rng.normal([0.3, 0.05, 0.9], 0.01, size=(100, 3))
    pts = np.concatenate([a, b])
    seeds = pts[[0, 5, 250, 299]]
    modes, dens = mean_shift(torch.tensor(seeds)[None], torch.tensor(pts)[None], 0.04, max_iterations=200, tolerance=1e-9)
    for s, m in zip(seeds, modes[0].double().numpy(), strict=True):
        np.testing.assert_allclose(m, slow_mean_shift(s, pts, 0.04), atol=1e-5)
    assert dens[0, 0] > dens[0, 2]  # the larger cluster is denser
    # Padding (mask False) does not move the modes.
    padded = np.concatenate([pts, np.full((50, 3), 5.0)])
    mask = torch.tensor([True] * 300 + [False] * 50)[None]
    modes_p, _ = mean_shift(torch.tensor(seeds)[None], torch.tensor(padded)[None], 0.04, mask, 200, 1e-9)
    torch.testing.assert_close(modes_p, modes, atol=1e-6, rtol=0)


def random_boxes(rng: np.random.Generator, n: int):
    Rs = np.stack([random_rotation(rng) for _ in range(n)])
    ts = rng.normal([0, 0, 1.0], 0.2, size=(n, 3))
    es = rng.uniform(0.03, 0.3, size=(n, 3))
    corners = ts[:, None] + np.einsum("nij,nkj->nki", Rs, NOCS_CORNER_SIGNS[None] * es[:, None] / 2)
    return Rs, ts, es, corners


def test_box_fit_is_exact_on_exact_corners() -> None:
    rng = np.random.default_rng(1)
    Rs, ts, es, corners = random_boxes(rng, 20)
    fit = fit_boxes_to_corners(torch.tensor(corners), refine_iterations=10)
    assert fit.valid.all() and fit.reason == [""] * 20
    np.testing.assert_allclose(fit.R.numpy(), Rs, atol=1e-9)
    np.testing.assert_allclose(fit.t.numpy(), ts, atol=1e-12)
    np.testing.assert_allclose(fit.extents.numpy(), es, atol=1e-9)
    assert fit.rmse.max() < 1e-9


def box_cost(params: np.ndarray, Y: np.ndarray) -> float:
    R = Rotation.from_rotvec(params[:3]).as_matrix()
    t, e = params[3:6], params[6:9]
    pred = t + (NOCS_CORNER_SIGNS / 2 * e) @ R.T
    return float(((pred - Y) ** 2).sum())


def test_box_fit_is_a_least_squares_optimum_on_noisy_corners() -> None:
    """Oracle: a generic optimiser started at our solution cannot improve it."""
    rng = np.random.default_rng(2)
    _, _, _, corners = random_boxes(rng, 6)
    noisy = corners + rng.normal(0, 0.01, corners.shape)
    fits = [fit_boxes_to_corners(torch.tensor(noisy), refine_iterations=k) for k in (0, 2, 50)]
    rmse = np.stack([f.rmse.numpy() for f in fits])
    assert (np.diff(rmse, axis=0) <= 1e-12).all()  # alternation never increases the residual
    f = fits[-1]
    for i in range(6):
        x0 = np.concatenate([Rotation.from_matrix(f.R[i].numpy()).as_rotvec(), f.t[i].numpy(), f.extents[i].numpy()])
        c0 = box_cost(x0, noisy[i])
        res = minimize(box_cost, x0, args=(noisy[i],), method="BFGS", options={"gtol": 1e-12})
        assert res.fun >= c0 - 1e-9 * max(1.0, c0)
        assert abs(c0 / 8 - float(f.rmse[i]) ** 2) < 1e-12


def test_box_fit_flags_degenerate_corners_without_nan() -> None:
    rng = np.random.default_rng(3)
    _, _, _, good = random_boxes(rng, 1)
    same = np.repeat(good[:, :1], 8, axis=1)  # all corners coincide
    line = good[:, :1] + np.linspace(0, 0.2, 8)[None, :, None] * np.array([1.0, 2.0, 0.5])  # collinear
    flat = good.copy()
    flat[0] = good[0].mean(0) + (good[0] - good[0].mean(0)) * np.array([1.0, 1.0, 0.0])  # planar
    nan = good.copy()
    nan[0, 3, 1] = np.nan
    fit = fit_boxes_to_corners(torch.tensor(np.concatenate([good, same, line, flat, nan])), min_extent=0.005)
    assert fit.valid.tolist() == [True, False, False, False, False]
    assert "degenerate" in fit.reason[1] and "degenerate" in fit.reason[2]
    assert "flat" in fit.reason[3] and "non-finite" in fit.reason[4]
    for x in (fit.R, fit.t[:4], fit.extents, fit.rmse):
        assert torch.isfinite(x).all()


@pytest.mark.parametrize("seed", [0, 1])
def test_voting_recovers_gt_poses_from_noisy_votes(seed: int) -> None:
    batch = synthetic_box_batch(2, 180, 240, 4096, n_objects=4, seed=seed)
    outputs = noisy_outputs(batch, noise=0.005, seed=seed)
    dropped: list[DroppedInstance] = []
    cfg = VotingConfig(symmetric_equal_xz=False)
    results = vote_poses(outputs, batch["cloud"], cfg, dropped=dropped)
    assert len(results) == 2 and not dropped
    for b, dets in enumerate(results):
        assert len(dets) == 4
        matched = set()
        for d in dets:
            rot, dt, dext, m = match_errors(d, batch, b)
            assert rot < 2.0 and dt < 0.005 and dext < 0.005, (rot, dt, dext)
            assert d.class_id == int(batch["gt_class_ids"][b, m])
            matched.add(m)
            # NOCS form: unit-norm scales, proper rotation, points of the right instance.
            assert abs(np.linalg.norm(d.scales) - 1) < 1e-9
            assert np.linalg.det(d.sRT[:3, :3]) > 0
            inst = batch["instance_labels"][b, d.point_indices].numpy()
            assert (inst == m + 1).mean() > 0.99
            assert 0.5 < d.score <= 1.0
            assert d.corners.shape == (8, 3) and d.point_indices.dtype == np.int64
        assert matched == {0, 1, 2, 3}


def test_voting_survives_outliers_and_the_score_reflects_vote_quality() -> None:
    batch = synthetic_box_batch(1, 180, 240, 4096, n_objects=3, seed=4)
    cfg = VotingConfig(symmetric_equal_xz=False)
    clean = vote_poses(noisy_outputs(batch, 0.005, seed=1), batch["cloud"], cfg)[0]
    # 30% of the points vote wildly for both centre and corners: clustering drops them.
    wild = vote_poses(noisy_outputs(batch, 0.005, 1, 0.3, centre_outliers=True), batch["cloud"], cfg)[0]
    # 30% of the points vote wildly for the corners only: they stay in the instance.
    bad_kp = vote_poses(noisy_outputs(batch, 0.005, 1, 0.3), batch["cloud"], cfg)[0]
    for dets in (wild, bad_kp):
        assert len(dets) == 3
        for d in dets:
            rot, dt, dext, _ = match_errors(d, batch, 0)
            assert rot < 2.0 and dt < 0.005 and dext < 0.005, (rot, dt, dext)
    # Corner-vote agreement is the score's second factor: ~0.7 with 30% corner outliers.
    assert np.mean([d.score for d in clean]) > 0.95
    assert 0.6 < np.mean([d.score for d in bad_kp]) < 0.8


def test_gt_segmentation_mode_and_instance_labels() -> None:
    batch = synthetic_box_batch(1, 120, 160, 2048, n_objects=3, seed=5)
    outputs = noisy_outputs(batch, 0.005)
    # Predicted segmentation is garbage (everything "bottle"), GT labels rescue it.
    outputs["seg_logits"] = torch.zeros_like(outputs["seg_logits"])
    outputs["seg_logits"][:, 1] = 5.0
    cfg = VotingConfig(symmetric_equal_xz=False)
    gtseg = vote_poses(outputs, batch["cloud"], cfg, labels=batch["labels"])[0]
    gtinst = vote_poses(outputs, batch["cloud"], cfg, labels=batch["labels"], instance_labels=batch["instance_labels"])[0]
    for dets in (gtseg, gtinst):
        assert len(dets) == 3
        assert sorted(d.class_id for d in dets) == sorted(batch["gt_class_ids"][0].tolist())
        for d in dets:
            rot, dt, _, _ = match_errors(d, batch, 0)
            assert rot < 2.0 and dt < 0.005
    # With GT instances each detection holds exactly its instance's points.
    for d in gtinst:
        assert len(np.unique(batch["instance_labels"][0, d.point_indices].numpy())) == 1
    with pytest.raises(ValueError, match="instance_labels"):
        vote_poses(outputs, batch["cloud"], cfg, instance_labels=batch["instance_labels"])


def test_symmetric_classes_get_equal_x_and_z_extents() -> None:
    batch = synthetic_box_batch(1, 120, 160, 2048, n_objects=3, seed=6, class_ids=(1, 2, 4))
    dets = vote_poses(noisy_outputs(batch, 0.002), batch["cloud"], VotingConfig(symmetric_equal_xz=True))[0]
    assert len(dets) == 3
    for d in dets:
        assert d.scales[0] == pytest.approx(d.scales[2])
        _, t, _ = split_sRT(d.sRT)
        assert match_errors(d, batch, 0)[1] < 0.005
    mugs = synthetic_box_batch(1, 120, 160, 2048, n_objects=2, seed=6, class_ids=(6,))
    for d in vote_poses(noisy_outputs(mugs, 0.002), mugs["cloud"], VotingConfig(symmetric_equal_xz=True))[0]:
        assert match_errors(d, mugs, 0)[2] < 0.005  # mugs keep their own x and z


def test_degenerate_votes_are_dropped_with_a_reason(caplog) -> None:
    batch = synthetic_box_batch(1, 120, 160, 2048, n_objects=2, seed=7)
    outputs = noisy_outputs(batch, 0.0)
    fg = batch["labels"][0] > 0
    first = int(batch["gt_class_ids"][0, 0])
    inst1 = batch["instance_labels"][0] == 1
    # Instance 1: every corner vote lands on the object centre -> coincident corners.
    xyz = batch["cloud"][0, :, :3]
    centre = batch["gt_sRT"][0, 0, :3, 3]
    outputs["kp_offsets"][0, inst1] = (xyz[inst1] - centre)[:, None, :].expand(-1, 8, -1)
    dropped: list[DroppedInstance] = []
    with caplog.at_level(logging.DEBUG, logger="posenet.voting"):
        dets = vote_poses(outputs, batch["cloud"], VotingConfig(), dropped=dropped)[0]
    assert len(dets) == 1 and all(np.isfinite(d.sRT).all() for d in dets)
    assert any(r.class_id == first and "degenerate" in r.reason for r in dropped)
    assert "degenerate" in caplog.text
    # Too few points of a class.
    few = {k: v.clone() for k, v in outputs.items()}
    few["seg_logits"][0, :, fg] = 0.0
    few["seg_logits"][0, 0, fg] = 6.0
    few["seg_logits"][0, 3, torch.nonzero(fg)[:3, 0]] = 20.0
    dropped = []
    assert vote_poses(few, batch["cloud"], VotingConfig(), dropped=dropped)[0] == []
    assert dropped and "too few" in dropped[0].reason and dropped[0].class_id == 3


def test_empty_frames_and_input_validation() -> None:
    batch = synthetic_box_batch(2, 60, 80, 1024, n_objects=1, seed=8)
    outputs = noisy_outputs(batch, 0.0)
    outputs["seg_logits"][1] = 0.0
    outputs["seg_logits"][1, 0] = 5.0  # sample 1: background only
    res = vote_poses(outputs, batch["cloud"])
    assert len(res) == 2 and len(res[0]) == 1 and res[1] == []
    with pytest.raises(ValueError, match="kp_offsets"):
        vote_poses({**outputs, "kp_offsets": outputs["kp_offsets"][:, :, :4]}, batch["cloud"])
    with pytest.raises(ValueError, match="seg_logits"):
        vote_poses({k: v for k, v in outputs.items() if k != "seg_logits"}, batch["cloud"])
    with pytest.raises(ValueError, match="bandwidth"):
        VotingConfig(bandwidth=0.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_two_touching_mugs_are_two_instances(seed: int) -> None:
    """Two mugs of 4 cm radius side by side (centres 8 cm apart), whose centre votes scatter
    1.5 cm as a CPU-trained network's do, are two instances with the default bandwidth; the
    0.04 m of FFB6D merged them into one (behind many of the top-down view's wrong mug
    boxes)."""
    g = torch.Generator().manual_seed(seed)
    votes = torch.cat([0.015 * torch.randn(80, 3, generator=g),
                       0.015 * torch.randn(80, 3, generator=g) + torch.tensor([0.08, 0.0, 0.0])])
    modes, assign = cluster_centre_votes(votes, VotingConfig())
    assert modes.shape[0] == 2
    first = assign[:80].mode().values
    assert (assign[:80] == first).float().mean() > 0.9 and (assign[80:] == 1 - first).float().mean() > 0.9
    merged, _ = cluster_centre_votes(votes, VotingConfig(bandwidth=0.04, assign_radius=0.08))
    assert merged.shape[0] == 1
