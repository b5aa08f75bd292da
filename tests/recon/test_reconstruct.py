"""The whole pipeline, its config files, bad input, and the command line."""

import json
import logging
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from config_checks import assert_carries, set_leaves

from data.nocs_format import read_frame
from data.typed_config import from_dict
from recon.collision import penetration_depth, pose_hulls
from recon.cover import CoverConfig
from recon.metrics import evaluate_twin, scene_chamfer
from recon.oracle import OracleConfig, PoseNoise, oracle_detections
from recon.reconstruct import (
    ReconConfig,
    load_ground_truth,
    load_scene_frames,
    reconstruct_scene,
    scene_folders,
)
from recon.recover import RecoveryConfig

CONFIGS = sorted((Path(__file__).resolve().parents[2] / "configs" / "recon").glob("*.yaml"))


def max_penetration(spec, db):
    h = [pose_hulls(db.get(o.category, o.model_id), o) for o in spec.objects]
    return max((penetration_depth(h[i], h[j]) for i in range(len(h)) for j in range(i + 1, len(h))), default=0.0)


@pytest.mark.parametrize("refine", [False, True])
def test_exact_oracle_in_closed_set_reproduces_the_scene(recon_scene_dir, small_db, surface, refine):
    """The thesis's pipeline (matching, support, refinement) on exact detections; the cover of
    the observation, which adds a margin to every observed range, is checked below."""
    cfg = ReconConfig(model_set="closed", depth="clean", oracle=OracleConfig(noise=None), refine=refine,
                      cover=CoverConfig(enabled=False))
    res = reconstruct_scene(recon_scene_dir, small_db, cfg)
    gt = load_ground_truth(recon_scene_dir)
    m = evaluate_twin(gt, res.spec, small_db)
    assert m.scene.mm < 1.0, [(o["model_id"], o["twin_model_id"], o["chamfer_mm"]) for o in m.objects]
    assert not m.stability.unstable
    # Each object is reproduced: same category, same metric box, and a surface within the
    # same-shape tolerance of the original's. The model id itself is not asserted: two
    # procedural cans rescaled to one box are a fraction of a millimetre apart, so another can
    # may win; for the other categories only the original model is that close.
    assert [o.instance_id for o in res.spec.objects] == [o.instance_id for o in gt.objects]
    for o, t in zip(gt.objects, res.spec.objects, strict=True):
        assert t.category == o.category
        model, twin_model = small_db.get(o.category, o.model_id), small_db.get(t.category, t.model_id)
        np.testing.assert_allclose(twin_model.extents * t.mesh_scale, model.extents * o.mesh_scale, atol=1e-4)
        gap = surface.mm(twin_model, t.mesh_scale, model, o.mesh_scale)
        assert gap < surface.tolerance_mm, (o.instance_id, o.model_id, t.model_id, gap)
    assert abs(res.plane.top_z - gt.table.top_z) < 1e-3 and res.spec.table.top_z == res.plane.top_z
    if refine:
        assert res.refinement is not None and res.refinement.resolved


def test_exact_oracle_stays_close_with_the_cover(recon_scene_dir, small_db):
    """recon's defaults grow and move each box to hold its observed points plus a 2 mm margin
    (``CoverConfig.edge_margin_m``): exact boxes move by a few millimetres at most."""
    cfg = ReconConfig(model_set="closed", depth="clean", oracle=OracleConfig(noise=None), refine=False)
    res = reconstruct_scene(recon_scene_dir, small_db, cfg)
    m = evaluate_twin(load_ground_truth(recon_scene_dir), res.spec, small_db)
    assert m.scene.mm < 2.5, [(o["model_id"], o["chamfer_mm"]) for o in m.objects]
    assert all("cover" in rec for rec in res.spec.provenance["objects"])


def test_noisy_open_set_twin_is_physically_valid(recon_scene_dir, small_db):
    res = reconstruct_scene(recon_scene_dir, small_db, ReconConfig())  # oracle + 5 deg / 1 cm / 5 %, noisy depth
    spec = res.spec
    gt = load_ground_truth(recon_scene_dir)
    assert len(spec.objects) == len(gt.objects) and not res.skipped
    assert {o.model_id for o in spec.objects} <= {m.model_id for m in small_db.models(split="train")}
    assert max_penetration(spec, small_db) == 0.0
    assert all(o.tilt_deg < 1e-6 for o in spec.objects)
    assert res.refinement.stability is not None and not res.refinement.stability["unstable"]
    prov = spec.provenance
    assert prov["detector"] == "oracle" and prov["model_set"] == "open" and prov["pose_noise"]["rot_deg"] == 5.0
    for rec, o in zip(prov["objects"], spec.objects, strict=True):
        assert rec["instance_id"] == o.instance_id and rec["model_id"] == o.model_id
        assert rec["distance_mm"] >= 0 and rec["detection"]["source"] == "oracle"
    # Geometry stays close: a few millimetres of scene Chamfer distance.
    assert scene_chamfer(gt, spec, small_db).mm < 15.0
    # The twin round-trips through JSON.
    from data.scene_spec import SceneSpec

    assert SceneSpec.from_dict(json.loads(json.dumps(spec.to_dict(), default=float))).objects == spec.objects


class CorruptingPredictor:
    """A detector whose output has the defects real networks produce: a detection without
    points, one of a class the database has no models of, one with a NaN pose."""

    def __init__(self, frame):
        self.frame = frame

    def predict(self, rgb, depth, intrinsics):
        assert rgb.shape[:2] == depth.shape and intrinsics.shape == (3, 3)
        dets = oracle_detections(self.frame, "noisy", OracleConfig(noise=None))
        dets[0].points = np.zeros((0, 3))
        dets[1].class_id = 3  # camera
        dets[2].sRT = dets[2].sRT.copy()
        dets[2].sRT[0, 3] = np.nan
        return dets


def test_bad_detections_are_skipped_with_a_reason(recon_scene_dir, small_db, caplog):
    frame = read_frame(recon_scene_dir, "0000")
    n = len(frame.instances)
    thesis = ReconConfig(detector="predictor", recovery=RecoveryConfig(enabled=False))
    with caplog.at_level(logging.WARNING):
        res = reconstruct_scene([frame], small_db, thesis, predictor=CorruptingPredictor(frame))
    reasons = sorted(s["reason"] for s in res.skipped)
    assert len(reasons) == 3
    assert any("0 observed points" in r for r in reasons)
    assert any("not a tabletop category" in r for r in reasons)
    assert any("non-finite pose" in r for r in reasons)
    assert len(res.spec.objects) == n - 3
    assert "skipping" in caplog.text
    assert max_penetration(res.spec, small_db) == 0.0
    # With recovery (the default), an unusable detection explains none of its pixels, so the
    # three objects come back from the depth (two that touch, as here the first two, may come
    # back as one).
    res = reconstruct_scene([frame], small_db, ReconConfig(detector="predictor"), predictor=CorruptingPredictor(frame))
    recovered = [m for m in res.matches if m.detection.info.get("source") == "recovered"]
    assert len(recovered) >= 2 and len(res.spec.objects) == n - 3 + len(recovered), \
        [m.detection.category for m in recovered]
    assert max_penetration(res.spec, small_db) == 0.0
    with pytest.raises(ValueError, match="no predictor"):
        reconstruct_scene([frame], small_db, ReconConfig(detector="predictor"))


class FloodingPredictor:
    """A detector that reports every object three times with falling scores, as a poorly
    trained network's overlapping boxes do."""

    def __init__(self, frame):
        self.frame = frame

    def predict(self, rgb, depth, intrinsics):
        import copy

        dets = []
        for k, score in enumerate((0.9, 0.5, 0.2)):
            for d in oracle_detections(self.frame, "noisy", OracleConfig(noise=None)):
                d = copy.deepcopy(d)
                d.score = score - 0.01 * d.instance_id
                d.instance_id += 100 * k
                dets.append(d)
        return dets


def test_max_detections_keeps_the_highest_scores_in_the_detectors_order(recon_scene_dir, small_db):
    frame = read_frame(recon_scene_dir, "0000")
    n = len(frame.instances)
    cfg = ReconConfig(detector="predictor", max_detections=n, refine=False)
    res = reconstruct_scene([frame], small_db, cfg, predictor=FloodingPredictor(frame))
    assert len(res.skipped) == 2 * n
    assert all("max_detections" in s["reason"] for s in res.skipped)
    kept = [d.instance_id for d in res.detections]
    assert kept == sorted(kept) and max(kept) < 100  # the first, best-scored copy of each object
    with pytest.raises(ValueError, match="max_detections"):
        ReconConfig(max_detections=0)


def test_all_views_are_fused(recon_scene_dir, small_db):
    cfg = ReconConfig(views="all", oracle=OracleConfig(noise=PoseNoise(3.0, 0.005, 0.03)))
    res = reconstruct_scene(recon_scene_dir, small_db, cfg)
    gt = load_ground_truth(recon_scene_dir)
    assert len(res.spec.objects) == len(gt.objects)
    assert res.spec.provenance["views"] == ["0000", "0500"]
    assert all(d.info["source"] == "fusion" for d in res.detections)
    assert not res.refinement.stability["unstable"]


def test_plane_baseline_through_the_pipeline(recon_scene_dir, small_db):
    res = reconstruct_scene(recon_scene_dir, small_db, ReconConfig(method="planes", refine=False))
    assert len(res.spec.objects) == len(load_ground_truth(recon_scene_dir).objects)
    assert res.matches == [] and res.refinement is None
    assert all(o.extents_scale == (1.0, 1.0, 1.0) for o in res.spec.objects)  # 1-DoF scale only


@pytest.mark.parametrize("path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_every_config_file_builds(path):
    """The built ReconConfig holds every value the file sets (sections become their config
    dataclasses, lists the declared tuples) and the defaults wherever the file is silent; a
    file holds only values that differ from the defaults (default.yaml: none)."""
    raw = yaml.safe_load(path.read_text()) or {}
    cfg = ReconConfig.from_yaml(path)
    assert assert_carries(cfg, raw, ReconConfig(), path.name) == len(set_leaves(raw))
    assert (cfg == ReconConfig()) is (path.name == "default.yaml" and not set_leaves(raw))
    assert isinstance(cfg.matching.model_points, int) and isinstance(cfg.table.size, tuple)
    assert isinstance(cfg.oracle, OracleConfig) and (cfg.oracle.noise is None or isinstance(cfg.oracle.noise, PoseNoise))
    # A command-line override replaces the file's value and nothing else.
    flipped = ReconConfig.from_yaml(path, refine=not cfg.refine)
    assert flipped.refine is (not cfg.refine) and replace(flipped, refine=cfg.refine) == cfg


def test_config_errors_name_the_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("matching: {distnace: one-way}\n")
    with pytest.raises(ValueError, match="distnace"):
        ReconConfig.from_yaml(bad)
    with pytest.raises(ValueError, match="method"):
        ReconConfig(method="magic")
    with pytest.raises(ValueError, match="views"):
        ReconConfig(views="sideways")
    cfg = from_dict(ReconConfig, {"oracle": {"noise": None}, "views": [0, 500]}, "inline")
    assert cfg.oracle.noise is None and cfg.views == [0, 500]


def test_frame_loading(recon_scene_dir, tmp_path):
    assert [f.frame_id for f in load_scene_frames(recon_scene_dir, "top-down")] == ["0000"]
    assert [f.frame_id for f in load_scene_frames(recon_scene_dir, [500])] == ["0500"]
    with pytest.raises(ValueError, match="views"):
        load_scene_frames(recon_scene_dir, [7])
    assert scene_folders(recon_scene_dir.parent) == [recon_scene_dir]
    with pytest.raises(ValueError, match="no frames"):
        scene_folders(tmp_path)


def test_command_line_writes_twins_and_a_summary(recon_scene_dir, small_db, tmp_path):
    from recon.__main__ import main

    out = tmp_path / "out"
    rc = main(["--frames", str(recon_scene_dir.parent), "--oracle", "--db", str(small_db.root), "--out", str(out),
               "--pose-noise", "0", "--depth", "clean", "--closed-set", "--no-refine", "--no-cover", "--no-png"])
    assert rc == 0
    sid = recon_scene_dir.name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["summary"]["scenes"] == 1 and summary["summary"]["unstable_scenes"] == 0
    assert summary["summary"]["scene_chamfer_mm_mean"] < 1.0  # exact boxes, kept as they are
    assert summary["config"]["refine"] is False and summary["config"]["oracle"]["noise"] is None
    assert summary["config"]["cover"]["enabled"] is False
    from data.scene_spec import SceneSpec

    twin = SceneSpec.load(out / f"{sid}.json")
    assert twin.provenance["model_set"] == "closed"
    assert main(["--frames", str(tmp_path / "nowhere"), "--oracle", "--out", str(out)]) == 2


@pytest.mark.render
def test_comparison_picture(recon_scene_dir, small_db, tmp_path):
    from recon.visualize import save_comparison

    res = reconstruct_scene(recon_scene_dir, small_db, replace(ReconConfig(), refine=False))
    path = save_comparison(tmp_path / "cmp.png", res.spec, small_db, load_ground_truth(recon_scene_dir), 96, 72)
    img = cv2.imread(str(path))
    assert img.shape == (2 * 72, 2 * 96, 3)
    assert img.std() > 5  # not a blank picture


def test_database_is_found_from_dataset_json_and_never_built(small_db, tmp_path):
    from data.atomic import write_json_atomic
    from data.config import DatasetConfig, ObjectsConfig
    from recon.__main__ import find_database

    scene = tmp_path / "ds" / "test" / "test_00000"
    scene.mkdir(parents=True)
    cfg = DatasetConfig(objects=ObjectsConfig(root=str(small_db.root)))
    write_json_atomic(tmp_path / "ds" / "dataset.json", {"config": json.loads(json.dumps(cfg.to_dict(), default=str))})
    assert find_database(scene, None).root == small_db.root
    missing = DatasetConfig(objects=ObjectsConfig(root=str(tmp_path / "no-db")))
    write_json_atomic(tmp_path / "ds" / "dataset.json", {"config": json.loads(json.dumps(missing.to_dict(), default=str))})
    with pytest.raises(FileNotFoundError, match="no-db"):
        find_database(scene, None)
    assert not (tmp_path / "no-db").exists()
    with pytest.raises(FileNotFoundError, match="--db"):
        find_database(tmp_path, None)


def test_command_line_runs_a_real_predictor_bundle(recon_scene_dir, small_db, tmp_path):
    """Plumbing of --checkpoint: an exported bundle of an untrained tiny FFB6D-8OBB. Its
    detections are arbitrary; whatever they are, the twin must be a valid SceneSpec."""
    import torch

    from data.sampling import InputConfig
    from data.scene_spec import SceneSpec
    from posenet.export import make_bundle, save_bundle
    from posenet.network import FFB6D, FFB6DConfig
    from posenet.voting import VotingConfig
    from recon.__main__ import main

    torch.manual_seed(0)
    net_cfg = FFB6DConfig.tiny(image_width=64, image_height=48, n_points=1024)
    bundle = make_bundle(net_cfg, FFB6D(net_cfg).state_dict(), InputConfig(image_size=(64, 48), n_points=1024),
                         VotingConfig(), ["BG", "bottle", "bowl", "camera", "can", "laptop", "mug"])
    ckpt = save_bundle(bundle, tmp_path / "model.pt")
    out = tmp_path / "out"
    rc = main(["--frames", str(recon_scene_dir), "--checkpoint", str(ckpt), "--db", str(small_db.root),
               "--out", str(out), "--no-png", "--no-simulate"])
    assert rc == 0
    twin = SceneSpec.load(out / f"{recon_scene_dir.name}.json")
    assert twin.provenance["detector"] == "predictor"
    summary = json.loads((out / "summary.json").read_text())["scenes"][0]
    assert summary["scene_chamfer_mm"] is None or summary["scene_chamfer_mm"] >= 0
    for skip in summary["skipped"]:
        assert skip["reason"]
