"""The Contact-GraspNet baseline's wiring: its configuration (and the digests it must leave
alone), the local region, the candidate ranking and the command line."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from grasp.baselines.cgn.gripper import cgn_grasp_pose, tcp_from_cgn
from grasp.baselines.cgn.method import candidates_for
from grasp.baselines.cgn.predictor import Prediction, Region, cut_to, local_region
from grasp.config import METHODS, NOISY_METHODS, CGNConfig, GraspConfig, load_config

ROOT = Path(__file__).resolve().parents[2]


def _digest_without_cgn(cfg: GraspConfig) -> str:
    """The digest as it was computed before the cgn (and the later transfer and active) sections existed."""
    d = dataclasses.asdict(cfg)
    del d["cgn"], d["transfer"], d["active"]
    return hashlib.sha1(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:12]


@pytest.mark.parametrize("name", ["default.yaml", "thesis_simple.yaml", None])
def test_the_cgn_section_at_its_defaults_leaves_every_earlier_digest_unchanged(name):
    cfg = GraspConfig() if name is None else load_config(ROOT / "configs/grasp" / name)
    for c in (cfg, cfg.with_overrides(noisy=True), cfg.with_overrides(cost="between_fingers")):
        assert c.digest() == _digest_without_cgn(c)
        for method in ("oracle", "antipodal"):  # recon reads the transfer section: tests/grasp/test_transfer.py
            assert c.digest(method) == c.digest()
    # the method that reads the section always counts it; any other setting of it changes every digest
    assert cfg.digest("cgn") != cfg.digest()
    changed = dataclasses.replace(cfg, cgn=CGNConfig(min_confidence=0.5))
    assert changed.digest() != cfg.digest() and changed.digest("cgn") != cfg.digest("cgn")


def test_cgn_config_checks_its_values():
    assert "cgn" in METHODS and set(NOISY_METHODS) == {"antipodal", "cgn", "explore"}
    with pytest.raises(ValueError, match="input_frame"):
        CGNConfig(input_frame="robot")
    with pytest.raises(ValueError, match="num_points"):
        CGNConfig(num_points=1000)
    with pytest.raises(ValueError, match="region_min_m"):
        CGNConfig(region_min_m=0.7)
    with pytest.raises(ValueError, match="min_confidence"):
        CGNConfig(min_confidence=1.0)
    from grasp.config import config_from_dict

    assert config_from_dict({"cgn": {"min_confidence": 0.4}}).cgn.min_confidence == 0.4
    with pytest.raises(ValueError, match="cgn.*min_confidenc"):
        config_from_dict({"cgn": {"min_confidenc": 0.4}}, "x.yaml")


def test_local_region_is_the_cube_around_the_target_clipped_to_its_bounds():
    rng = np.random.default_rng(0)
    table = np.column_stack([rng.uniform(-0.5, 0.5, 4000), rng.uniform(-0.5, 0.5, 4000), np.zeros(4000)])
    can = np.column_stack([rng.uniform(0.07, 0.13, 500), rng.uniform(-0.03, 0.03, 500), rng.uniform(0, 0.12, 500)])
    stray = np.array([[0.1, 0.0, 0.9]])  # a flying pixel labelled as the target: rejected as an outlier
    points = np.concatenate([table, can, stray])
    labels = np.concatenate([np.zeros(4000, int), np.ones(501, int)])
    region = local_region(points, labels, 1, CGNConfig())
    assert region.size == pytest.approx(0.3)  # 2 x 0.12 m, raised to the 0.3 m minimum
    assert np.allclose(region.centre, [0.1, 0.0, 0.06], atol=0.005)
    inside = np.all(np.abs(points - region.centre) < 0.15, axis=1)
    assert region.index.tolist() == np.flatnonzero(inside).tolist()
    assert len(np.intersect1d(region.index, np.arange(4000))) > 100  # the table around it too
    assert local_region(points, labels, 1, CGNConfig(region_scale=10.0)).size == pytest.approx(0.6)
    with pytest.raises(ValueError, match="no point of target 7"):
        local_region(points, labels, 7, CGNConfig())


def test_cut_to_is_a_random_order_without_repeats_unless_too_few():
    rng = np.random.default_rng(0)
    idx = cut_to(1000, 300, rng)
    assert len(set(idx.tolist())) == 300 and idx.max() < 1000
    padded = cut_to(100, 250, rng)
    assert len(padded) == 250 and set(padded.tolist()) == set(range(100))
    assert padded[:100].tolist() != list(range(100))  # shuffled: the grouping reads neighbours in index order


def _prediction(labels, confidence) -> Prediction:
    n = len(labels)
    c = np.column_stack([np.arange(n) * 0.01, np.zeros(n), np.full(n, 0.05)])
    a = np.tile([0.0, 0.0, -1.0], (n, 1))
    b = np.tile([1.0, 0.0, 0.0], (n, 1))
    w = np.full(n, 0.04)
    return Prediction(cgn_grasp_pose(c, a, b, w), c, a, b, w, np.asarray(confidence, float), np.asarray(labels),
                      Region(np.arange(n), np.zeros(3), 0.3), 0.0)


def test_candidates_are_the_target_grasps_by_confidence_each_then_flipped():
    pred = _prediction([1, 2, 1, 1, 0, 1], [0.5, 0.99, 0.9, 0.1, 0.95, 0.7])
    cands = candidates_for(pred, 1, CGNConfig(min_confidence=0.2))
    assert [round(-c.cost, 2) for c in cands] == [0.9, 0.9, 0.7, 0.7, 0.5, 0.5]
    assert np.allclose(cands[0].pose_world, tcp_from_cgn(pred.poses[2]))
    assert np.allclose(cands[1].pose_world, tcp_from_cgn(pred.poses[2], flip=True))
    assert all(c.width == pytest.approx(0.04) for c in cands)
    assert [round(-c.cost, 2) for c in candidates_for(pred, 1, CGNConfig(min_confidence=0.6, try_flipped=False))] \
        == [0.9, 0.7]
    assert candidates_for(pred, 3, CGNConfig()) == []


def test_the_command_line_takes_cgn_with_noisy_depth(tmp_path, capsys):
    from grasp.__main__ import main

    empty = tmp_path / "none"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match="no scene specs"):  # past the argument checks
        main(["benchmark", "--config", str(ROOT / "configs/grasp/default.yaml"), "--method", "cgn", "--noisy",
              "--scenes", str(empty), "--out", str(tmp_path / "o"), "--no-progress"])
    with pytest.raises(SystemExit) as exit_:
        main(["benchmark", "--method", "oracle", "--noisy", "--scenes", str(empty), "--out", str(tmp_path / "o")])
    assert exit_.value.code == 2 and "observe the scene" in capsys.readouterr().err
