"""Predictor: seeded inputs, network + voting, dense instance points in the original image."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from data.conventions import backproject
from data.sampling import InputConfig, prepare_inputs
from posenet.detection import Detection
from posenet.network import FFB6D, FFB6DConfig
from posenet.network.synthetic import synthetic_box_batch
from posenet.pixels import auto_dense_radius, propagate_labels
from posenet.predictor import Predictor
from posenet.voting import VotingConfig, vote_poses

NET = FFB6DConfig.tiny(image_width=64, image_height=48, n_points=1024)


def voting_network(cfg: FFB6DConfig = NET, seed: int = 0) -> FFB6D:
    """A randomly initialised network whose offset heads are turned so that voting finds
    boxes: near-zero centre offsets (votes = points) and corner offsets of an 8 cm cube.
    Segmentation stays random, so several classes and instances come out."""
    torch.manual_seed(seed)
    net = FFB6D(cfg).eval()
    signs = torch.tensor([[+1, +1, +1], [+1, +1, -1], [-1, +1, +1], [-1, +1, -1],
                          [+1, -1, +1], [+1, -1, -1], [-1, -1, +1], [-1, -1, -1]], dtype=torch.float32)
    with torch.no_grad():
        for head in (net.heads.ctr, net.heads.kp):
            head.net[-1].weight.mul_(0.01)
            head.net[-1].bias.zero_()
        # kp output channel k * 3 + j is keypoint k, axis j; offset = point - corner.
        net.heads.kp.net[-1].bias.copy_((-0.04 * signs).reshape(-1))
    return net


def scene(width=128, height=96, seed=0):
    """A synthetic RGB-D image (uint8 RGB, float32 depth in m, K) of boxes on a plane."""
    b = synthetic_box_batch(1, height, width, 64, n_objects=3, seed=seed)
    rgb = (b["rgb"][0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    depth = b["xyz_map"][0, 2].numpy().astype(np.float32)
    return rgb, depth, b["intrinsics"][0].double().numpy()


def brute_force_labels(depth, K, xyz_s, labels_s, radius, inputs):
    """Oracle: every valid pixel against every sampled point."""
    valid = (depth >= inputs.min_depth) & (depth <= inputs.max_depth)
    xyz = backproject(np.where(valid, depth, 0), K).reshape(-1, 3).astype(np.float64)
    out = np.zeros(depth.size, dtype=np.int64)
    for p in np.flatnonzero(valid.ravel()):
        d = np.linalg.norm(xyz_s - xyz[p], axis=1)
        j = int(np.argmin(d))
        if d[j] < radius:
            out[p] = labels_s[j]
    return out.reshape(depth.shape)


def test_propagate_labels_matches_brute_force_nearest_point():
    rgb, depth, K = scene(96, 72, seed=4)
    depth[10:14, 20:40] = 0.0  # a hole of invalid depth
    inputs = InputConfig(image_size=(48, 36), n_points=300)
    prep = prepare_inputs(rgb, depth, K, inputs, np.random.default_rng(0))
    xyz_s = prep["cloud"][:, :3].astype(np.float64)
    rng = np.random.default_rng(1)
    labels_s = np.zeros(len(xyz_s), dtype=np.int64)
    # Two "instances": the points in two spatial blobs.
    c1, c2 = xyz_s[rng.integers(len(xyz_s))], xyz_s[rng.integers(len(xyz_s))]
    labels_s[np.linalg.norm(xyz_s - c1, axis=1) < 0.12] = 1
    labels_s[np.linalg.norm(xyz_s - c2, axis=1) < 0.08] = 2
    assert (labels_s == 1).any() and (labels_s == 0).any()
    radius = 0.03
    got, xyz = propagate_labels(depth, K, xyz_s, labels_s, radius, inputs)
    want = brute_force_labels(depth, K, xyz_s, labels_s, radius, inputs)
    np.testing.assert_array_equal(got, want)
    assert (got[10:14, 20:40] == 0).all()
    np.testing.assert_allclose(xyz, backproject(depth, K), atol=1e-6)
    # Many more labelled pixels than labelled samples: the points are dense.
    assert (got > 0).sum() > 3 * (labels_s > 0).sum()


def test_auto_dense_radius_is_three_median_spacings():
    g = np.stack(np.meshgrid(np.arange(20), np.arange(20)), -1).reshape(-1, 2) * 0.01
    pts = np.c_[g, np.ones(len(g))]
    assert auto_dense_radius(pts) == pytest.approx(0.03)
    assert auto_dense_radius(pts * 100) == 0.05 and auto_dense_radius(pts * 0.01) == 0.005


def test_auto_dense_radius_counts_a_repeated_sample_point_once():
    """A foreground-focused sample repeats pixels when the objects have too few; the repeats
    (spacing 0) must not shrink the radius to its floor."""
    g = np.stack(np.meshgrid(np.arange(20), np.arange(20)), -1).reshape(-1, 2) * 0.01
    pts = np.c_[g, np.ones(len(g))]
    repeated = np.vstack([pts, pts[:300], pts[:300]])
    assert auto_dense_radius(repeated) == pytest.approx(0.03)


def make_predictor(**kw) -> Predictor:
    inputs = InputConfig(image_size=(NET.image_width, NET.image_height), n_points=NET.n_points)
    return Predictor(voting_network(), inputs, VotingConfig(), class_names=list("0123456"), **kw)


def test_predict_returns_detections_in_the_original_image():
    rgb, depth, K = scene(128, 96, seed=2)
    pred = make_predictor(seed=3)
    dets = pred.predict(rgb, depth, K)
    assert dets and all(isinstance(d, Detection) for d in dets)
    # Same as voting by hand on the same seeded inputs.
    prep = prepare_inputs(rgb, depth, K, pred.inputs, np.random.default_rng(3))
    batch = {k: torch.from_numpy(prep[k])[None] for k in ("rgb", "xyz_map", "cloud", "choose")}
    with torch.no_grad():
        voted = vote_poses(pred.network(batch), batch["cloud"], pred.voting)[0]
    assert [d.class_id for d in dets] == [v.class_id for v in voted]
    for k, (d, v) in enumerate(zip(dets, voted, strict=True)):
        np.testing.assert_allclose(d.sRT, v.sRT)
        np.testing.assert_allclose(d.scales, v.scales)
        assert d.score == v.score and d.info["fit_rmse"] == v.fit_rmse
        assert d.info["num_points_sampled"] == len(v.point_indices) and d.info["voted_index"] == k
    xyz_full = backproject(depth, K)
    masks = np.stack([d.mask for d in dets])
    assert masks.shape[1:] == depth.shape  # the original resolution, not the network's
    assert masks.sum(0).max() <= 1  # a pixel belongs to at most one instance
    for d in dets:
        assert d.instance_id >= 1 and d.info["num_points_dense"] == len(d.points) == d.mask.sum()
        np.testing.assert_allclose(d.points, xyz_full[d.mask], atol=1e-6)  # camera frame of the original image
        assert len(d.points) >= d.info["num_points_sampled"]
    assert pred.predict(rgb, depth, K)[0].sRT.tolist() == dets[0].sRT.tolist()  # seeded: reproducible


def test_predict_batch_equals_single_predictions_and_sparse_mode():
    frames = [scene(128, 96, seed=s) for s in (5, 6)]
    pred = make_predictor()
    batch = pred.predict_batch(frames, seeds=[1, 2])
    singles = [pred.predict(*f, seed=s) for f, s in zip(frames, (1, 2), strict=True)]
    for a, b in zip(batch, singles, strict=True):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_allclose(x.sRT, y.sRT, atol=1e-5)
            np.testing.assert_array_equal(x.mask, y.mask)
    sparse = pred.predict(*frames[0], seed=1, dense=False)
    for s, d in zip(sparse, singles[0], strict=True):
        # the same single-frame forward pass, so the same poses bit for bit; only the points differ
        np.testing.assert_array_equal(s.sRT, d.sRT)
        assert len(s.points) == s.info["num_points_sampled"] < len(d.points)
        assert s.mask.shape == frames[0][1].shape and 0 < s.mask.sum() <= len(s.points)
    with pytest.raises(ValueError, match="2 seeds for 1 frames"):
        pred.predict_batch(frames[:1], seeds=[1, 2])


def test_bad_inputs_are_refused_with_the_culprit():
    rgb, depth, K = scene(64, 48)
    pred = make_predictor()
    with pytest.raises(ValueError, match="rgb must be uint8"):
        pred.predict(rgb.astype(np.float32), depth, K)
    with pytest.raises(ValueError, match="depth must be"):
        pred.predict(rgb, depth[:10], K)
    with pytest.raises(ValueError, match="dense_radius"):
        make_predictor(dense_radius=0.0)
