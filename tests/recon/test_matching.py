"""CAD matching: batched scores against a naive reference, model retrieval, bad input."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from data.conventions import make_sRT, rot_x, rot_y
from posenet.detection import Detection
from recon.matching import (
    MatchingConfig,
    MatchingError,
    ModelBank,
    ModelMatcher,
    candidate_models,
    chamfer_scores,
    match_detections,
)


def naive_scores(obs, points, normals, extents, target, distance, trunc, camera, point_to_plane):
    """Reference: one model at a time, KD-trees, float64."""
    out = []
    for P, N, e in zip(points, normals, extents, strict=True):
        f = target / e
        Ps = P * f
        Ns = N / f
        Ns /= np.linalg.norm(Ns, axis=1, keepdims=True)
        dist, idx = cKDTree(Ps).query(obs)
        if point_to_plane:
            dist = np.abs(np.sum((obs - Ps[idx]) * Ns[idx], axis=1))
        fwd = np.minimum(dist, trunc).mean()
        if distance == "one-way":
            out.append(fwd)
            continue
        back = np.minimum(cKDTree(obs).query(Ps)[0], trunc)
        if distance == "two-way":
            out.append(0.5 * (fwd + back.mean()))
            continue
        facing = np.zeros(len(Ps), bool)
        for c in camera:
            facing |= np.sum((c - Ps) * Ns, axis=1) > 0
        out.append(0.5 * (fwd + back[facing].sum() / max(facing.sum(), 1)))
    return np.array(out)


@pytest.mark.parametrize("distance", ["one-way", "two-way", "visible"])
@pytest.mark.parametrize("point_to_plane", [True, False])
@pytest.mark.parametrize("chunk", [1, 3, 16])
def test_batched_scores_equal_the_naive_reference(distance, point_to_plane, chunk):
    rng = np.random.default_rng(0)
    M, S, n = 7, 300, 120
    points = rng.normal(0, 0.04, (M, S, 3))
    normals = rng.normal(size=(M, S, 3))
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    extents = rng.uniform(0.05, 0.15, (M, 3))
    target = np.array([0.1, 0.08, 0.12])
    obs = rng.normal(0, 0.05, (n, 3))
    cams = np.array([[0.0, 0.0, -0.8], [0.5, 0.0, -0.5]])
    bank = ModelBank("mug", [None] * M, torch.tensor(points).float(), torch.tensor(normals).float(),
                     torch.tensor(extents).float())
    got = chamfer_scores(torch.tensor(obs).float(), bank, torch.tensor(target).float(), distance, 0.03, chunk,
                         torch.tensor(cams).float(), point_to_plane).numpy()
    want = naive_scores(obs, points, normals, extents, target, distance, 0.03, cams, point_to_plane)
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=2e-6)


def synthetic_detection(model, R, t, stretch, n_points=800, seed=0):
    """A detection of ``model`` stretched per axis by ``stretch``: camera-frame points of its
    camera-facing surface (samples independent of the matcher's) and the exact 9-DoF pose."""
    pts, nrm = model.surface_points(3000)  # not the 4096 samples the matcher uses
    ext = model.extents * stretch
    P = (pts * stretch) @ R.T + t
    Nw = (nrm / stretch) @ R.T
    visible = np.sum(-P * Nw, axis=1) > 0  # camera at the origin
    P = P[visible]
    P = P[np.random.default_rng(seed).permutation(len(P))[:n_points]]
    diag = float(np.linalg.norm(ext))
    return Detection(class_id=model.class_id, score=0.9, sRT=make_sRT(R, t, diag), scales=ext / diag, points=P,
                     instance_id=3, info={"frame_id": "synthetic"})


SCORE_MARGIN_M = 2e-4
"""Scores closer than this (0.2 mm) are a tie: the cans' rescaled shapes differ by less."""


@pytest.mark.parametrize("category", ["bottle", "bowl", "can", "mug"])
@pytest.mark.parametrize("shortlist,distance", [(0, "one-way"), (2, "one-way"), (2, "two-way"), (2, "visible")])
def test_the_observed_model_wins_and_gets_its_3dof_rescaling(small_db, surface, category, shortlist, distance):
    models = small_db.models(category)
    target = models[1]
    R = rot_x(math.radians(-120)) @ rot_y(0.7)
    t = np.array([0.05, -0.02, 0.8])
    stretch = np.array([1.1, 0.92, 1.04])
    det = synthetic_detection(target, R, t, stretch)
    T_world = np.eye(4)
    T_world[:3, 3] = [0.0, 0.0, 1.0]
    matcher = ModelMatcher(small_db, "closed", MatchingConfig(shortlist=shortlist, seed=3, distance=distance))
    m = matcher.match(det, T_world)
    # Which model wins is only well-posed where the rescaled shapes differ: two procedural
    # cans rescaled to one box are a fraction of a millimetre apart, so the winner may be
    # another can (and a shortlist may drop the observed one). What must hold: the winner,
    # rescaled, is the observed surface (for bottles, bowls and mugs only the observed model
    # is), and it scores no worse than the observed model, which is among the best.
    assert m.model.category == category
    gap = surface.mm(m.model, m.placed.mesh_scale, target, stretch)
    assert gap < surface.tolerance_mm, (m.model.model_id, target.model_id, gap, m.candidates)
    full = ModelMatcher(small_db, "closed", MatchingConfig(shortlist=0, seed=3, distance=distance)).match(det, T_world)
    bank_ids = [x.model_id for x in matcher.bank(category).models]  # the order of all_distances
    true_score = float(full.all_distances[bank_ids.index(target.model_id)])
    assert true_score <= float(full.all_distances.min()) + SCORE_MARGIN_M, (true_score, full.candidates)
    assert m.distance_m <= true_score + SCORE_MARGIN_M, (m.candidates, true_score)
    # One-way point-to-plane is exact for the true model; the model-to-observation term of
    # "visible" is point-to-point to 512 observed points (a millimetre-level floor), and
    # "two-way" also counts the unseen back of the model (up to the truncation).
    assert m.distance_m < {"one-way": 1e-3, "visible": 4e-3, "two-way": 1e-2}[distance]
    # 3-DoF rescaling: the winner's box becomes the observed box, whichever model it is.
    np.testing.assert_allclose(m.model.extents * m.placed.mesh_scale, target.extents * stretch, rtol=1e-6)
    if m.model.model_id == target.model_id:
        np.testing.assert_allclose(m.placed.mesh_scale, stretch, rtol=1e-6)
    assert math.prod(m.placed.extents_scale) == pytest.approx(1.0)
    np.testing.assert_allclose(m.placed.pose[:3, :3], R, atol=1e-9)
    np.testing.assert_allclose(m.placed.position, t + [0, 0, 1.0], atol=1e-12)
    assert m.candidates[0] == (m.model.model_id, m.distance_m)
    prov = m.provenance()
    assert prov["model_id"] == m.model.model_id and prov["detection"]["instance_id"] == 3
    assert prov["distance"] == distance and prov["detection"]["n_points"] == len(det.points)


def test_open_set_uses_train_models_only(small_db):
    open_ = candidate_models(small_db, "mug", "open")
    closed = candidate_models(small_db, "mug", "closed")
    assert {m.split for m in open_} == {"train"}
    assert len(closed) == len(small_db.models("mug")) > len(open_)
    test_model = small_db.models("mug", split="test")[0]
    det = synthetic_detection(test_model, np.eye(3), np.array([0, 0, 0.7]), np.ones(3))
    m = ModelMatcher(small_db, "open").match(det, np.eye(4))
    assert m.model.split == "train"
    with pytest.raises(ValueError, match="model_set"):
        candidate_models(small_db, "mug", "everything")


def test_bad_detections_are_rejected_with_a_reason(small_db):
    model = small_db.models("can")[0]
    good = synthetic_detection(model, np.eye(3), np.array([0, 0, 0.7]), np.ones(3))
    matcher = ModelMatcher(small_db, "closed")
    empty = Detection(class_id=4, score=1.0, sRT=good.sRT, scales=good.scales, points=np.zeros((0, 3)), instance_id=5)
    with pytest.raises(MatchingError, match="0 observed points"):
        matcher.match(empty, np.eye(4))
    camera = Detection(class_id=3, score=1.0, sRT=good.sRT, scales=good.scales, points=good.points, instance_id=6)
    with pytest.raises(MatchingError, match="not a tabletop category"):
        matcher.match(camera, np.eye(4))
    with pytest.raises(ValueError, match="non-finite"):
        Detection(class_id=4, score=1.0, sRT=np.full((4, 4), np.nan), scales=good.scales, points=good.points)
    with pytest.raises(ValueError, match="unknown class id"):
        Detection(class_id=42, score=1.0, sRT=good.sRT, scales=good.scales, points=good.points)
    corrupted = synthetic_detection(model, np.eye(3), np.array([0, 0, 0.7]), np.ones(3))
    corrupted.sRT[0, 0] = np.nan  # mutated after construction
    with pytest.raises(MatchingError, match="non-finite pose"):
        matcher.match(corrupted, np.eye(4))
    flat = synthetic_detection(model, np.eye(3), np.array([0, 0, 0.7]), np.ones(3))
    flat.sRT[:3, :3] = np.diag([1.0, 1.0, -1.0])  # a reflection, not a similarity
    with pytest.raises(MatchingError, match="proper similarity"):
        matcher.match(flat, np.eye(4))
    matches, skipped = match_detections([good, empty, camera], small_db, np.eye(4), "closed")
    assert [m.detection.instance_id for m in matches] == [good.instance_id]
    assert [s["instance_id"] for s in skipped] == [5, 6]
    assert all(s["reason"] for s in skipped)


def test_config_is_validated():
    with pytest.raises(ValueError, match="distance"):
        MatchingConfig(distance="hausdorff")
    with pytest.raises(ValueError, match="point count"):
        MatchingConfig(model_points=4)
    with pytest.raises(ValueError, match="truncation"):
        MatchingConfig(truncation_m=0.0)
