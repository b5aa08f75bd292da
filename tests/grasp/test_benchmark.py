"""The benchmark: configuration files, scene discovery, the summary, resuming, crashes, CLI."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from config_checks import assert_carries, plain, set_leaves

from data.conventions import UPRIGHT
from data.scene_spec import PlacedObject, SceneSpec
from grasp.benchmark import (
    METHODS,
    BenchmarkSummary,
    GraspConfig,
    config_from_dict,
    find_scenes,
    find_twin,
    load_config,
    read_attempts,
    run_benchmark,
)
from grasp.success import CRASHED, SLIPPED, GraspOutcome

ROOT = Path(__file__).resolve().parents[2]


# ----------------------------------------------------------------------------- configuration


def test_default_config_file_spells_out_the_defaults():
    cfg = load_config(ROOT / "configs/grasp/default.yaml")
    assert cfg == GraspConfig()
    assert cfg.planner.time_step == cfg.world.physics.timestep == 1 / 240
    assert isinstance(cfg.world.robot.gripper_camera_pose, tuple)
    assert cfg.success.min_rise_m == 0.1 and cfg.success.tilt_limit_deg == 18.0


def leaf(obj, dotted: str):
    for name in dotted.split("."):
        obj = getattr(obj, name)
    return plain(obj)


@pytest.mark.parametrize("path", sorted((ROOT / "configs/grasp").glob("*.yaml")), ids=lambda p: p.name)
def test_every_config_file_loads(path):
    """Each file, read by the benchmark's loader, gives a GraspConfig that holds every value the
    file sets (and the defaults elsewhere); every value a file names differs from the default
    (the files hold only what differs: a line repeating a default would be dead), so a file
    other than default.yaml (which holds nothing) loads to another config."""
    raw = yaml.safe_load(path.read_text()) or {}
    cfg = load_config(path)
    assert isinstance(cfg, GraspConfig)
    default = GraspConfig()
    assert assert_carries(cfg, raw, default, path.name) == len(set_leaves(raw))
    for key, value in set_leaves(raw).items():
        assert value != leaf(default, key), f"{path.name}: {key} = {value!r} is the default"
    if path.name != "default.yaml":
        assert set_leaves(raw) and cfg != default and cfg.digest() != default.digest()
    # The same values through the dict reader (the benchmark's other entry point).
    assert config_from_dict(raw, path.name) == cfg


def test_bad_config_keys_and_values_are_named(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("execution:\n  colse_s: 1.0\n")
    with pytest.raises(ValueError, match=r"bad.yaml.execution.*colse_s"):
        load_config(bad)
    bad.write_text("world:\n  robot:\n    arm_stiffness: -1\n")
    with pytest.raises(ValueError, match="arm_stiffness"):
        load_config(bad)
    with pytest.raises(ValueError, match="hold_s"):
        config_from_dict({"execution": {"hold_s": 0.01}})
    with pytest.raises(FileNotFoundError, match="nothere"):
        load_config(tmp_path / "nothere.yaml")


def test_the_default_file_is_the_default_config_digest_included():
    """configs/grasp/default.yaml holds only what differs from the defaults; loading it gives the
    defaults bit for bit, so their digests (which key the cached attempts) agree."""
    from grasp.config import load_config

    cfg = load_config(Path(__file__).resolve().parents[2] / "configs" / "grasp" / "default.yaml")
    assert cfg == GraspConfig() and cfg.digest() == GraspConfig().digest() == "5637b7ef75d5"


def test_overrides_and_digest():
    cfg = GraspConfig()
    other = cfg.with_overrides(cost="between_fingers", noisy=True)
    assert other.antipodal.cost == "between_fingers" and other.explore.noisy_depth
    assert cfg.digest() == GraspConfig().digest() != other.digest()
    with pytest.raises(ValueError, match="cost"):
        cfg.with_overrides(cost="cheapest")
    from grasp.__main__ import METHODS as CLI_METHODS

    assert CLI_METHODS == METHODS


# ----------------------------------------------------------------------------- inputs


def test_scene_discovery(tmp_path):
    spec = SceneSpec("grasp_00000")
    for sid in ("grasp_00001", "grasp_00000"):
        dataclasses.replace(spec, scene_id=sid).save(tmp_path / "ds" / "grasp" / sid / "scene.json")
    found = find_scenes(tmp_path / "ds")
    assert [p.parent.name for p in found] == ["grasp_00000", "grasp_00001"]
    assert find_scenes(tmp_path / "ds" / "grasp") == found  # */scene.json
    assert find_scenes(str(tmp_path / "ds" / "grasp" / "*" / "scene.json")) == found
    assert find_scenes([found[1], found[0]]) == found
    flat = tmp_path / "flat"
    spec.save(flat / "a.json")
    assert find_scenes(flat) == [flat / "a.json"]
    with pytest.raises(FileNotFoundError, match="no scene specs"):
        find_scenes(tmp_path / "empty*")
    spec.save(tmp_path / "twins" / "grasp_00000.json")
    spec.save(tmp_path / "twins" / "grasp_00001" / "scene.json")
    assert find_twin(tmp_path / "twins", "grasp_00000").name == "grasp_00000.json"
    assert find_twin(tmp_path / "twins", "grasp_00001").parent.name == "grasp_00001"
    with pytest.raises(FileNotFoundError, match="grasp_00002"):
        find_twin(tmp_path / "twins", "grasp_00002")


# ----------------------------------------------------------------------------- summary


def _outcome(scene: str, target: int, cat: str, ok: bool, seconds: float, reason: str | None = None) -> GraspOutcome:
    return GraspOutcome(scene, target, cat, "oracle", success=ok, reason=None if ok else reason, wall_s=seconds)


def test_summary_counts():
    rows = [_outcome("a", 1, "can", True, 1.0), _outcome("a", 2, "can", False, 2.0, SLIPPED),
            _outcome("b", 1, "mug", True, 4.0), _outcome("b", 2, "bowl", False, 9.0, CRASHED)]
    s = BenchmarkSummary.from_outcomes(rows, "oracle", {"method": "oracle"})
    assert (s.n_attempts, s.n_success, s.n_scenes) == (4, 2, 2) and s.success_rate == 0.5
    assert s.per_category["can"] == {"attempts": 2, "success": 1, "rate": 0.5}
    assert s.per_category["mug"]["rate"] == 1.0 and s.per_category["bowl"]["rate"] == 0.0
    assert s.reasons == {SLIPPED: 1, CRASHED: 1}
    assert s.mean_s == 4.0 and s.median_s == 3.0
    md = s.to_markdown()
    assert "| can | 2 | 1 | 50.0% |" in md and "**50.0%**" in md and "| crashed | 1 |" in md


def test_a_torn_last_line_is_ignored_but_not_a_torn_middle(tmp_path):
    f = tmp_path / "attempts.jsonl"
    f.write_text('{"a": 1}\n{"b": 2}\n{"c": ')
    assert read_attempts(f) == [{"a": 1}, {"b": 2}]
    f.write_text('{"a": 1}\n{"b": \n{"c": 3}\n')
    with pytest.raises(ValueError, match="line 2"):
        read_attempts(f)


# ----------------------------------------------------------------------------- runs


def _upright(db, category: str, model_id: str, x: float, y: float, instance_id: int) -> PlacedObject:
    h = db.get(category, model_id).extents[1] if model_id in {m.model_id for m in db.models()} else 0.1
    T = np.eye(4)
    T[:3, :3] = UPRIGHT
    T[:3, 3] = (x, y, h / 2 + 0.0005)
    return PlacedObject.from_pose(category, model_id, T, instance_id=instance_id)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory, small_db) -> Path:
    """Two scenes: two graspable objects, and one whose model is not in the database."""
    root = tmp_path_factory.mktemp("grasp_scenes")
    SceneSpec("grasp_00000", objects=[_upright(small_db, "can", "can-0001", 0.0, -0.1, 1),
                                      _upright(small_db, "bottle", "bottle-0003", 0.05, 0.12, 2)],
              object_db=str(small_db.root)).save(root / "grasp" / "grasp_00000" / "scene.json")
    SceneSpec("grasp_00001", objects=[_upright(small_db, "can", "can-9999", 0.0, 0.0, 1)],
              object_db=str(small_db.root)).save(root / "grasp" / "grasp_00001" / "scene.json")
    return root


@pytest.mark.slow
def test_benchmark_records_crashes_resumes_and_summarises(scenes, tmp_path):
    out = tmp_path / "run"
    summary = run_benchmark(scenes, "oracle", GraspConfig(), out, progress=False)
    rows = read_attempts(out / "attempts.jsonl")
    assert [(r["outcome"]["scene_id"], r["outcome"]["target_id"]) for r in rows] == [
        ("grasp_00000", 1), ("grasp_00000", 2), ("grasp_00001", 1)]
    crashed = rows[2]["outcome"]
    assert crashed["reason"] == CRASHED and "can-9999" in crashed["message"]
    assert "Traceback" in crashed["traceback"] and crashed["category"] == "can"
    assert rows[0]["outcome"]["success"] and rows[1]["outcome"]["success"]  # the run went on after the crash
    assert summary.n_attempts == 3 and summary.n_success == 2 and summary.reasons == {CRASHED: 1}
    assert json.loads((out / "summary.json").read_text())["success_rate"] == pytest.approx(2 / 3)
    assert "**66.7%**" in (out / "summary.md").read_text()
    assert summary.mean_s > 0

    # a rerun skips every attempt already recorded
    text = (out / "attempts.jsonl").read_text()
    again = run_benchmark(scenes, "oracle", GraspConfig(), out, progress=False)
    assert (out / "attempts.jsonl").read_text() == text and again.n_attempts == 3
    # killed while writing the second line: the torn line is cut, and that attempt and the
    # ones never reached run again
    lines = text.splitlines(keepends=True)
    (out / "attempts.jsonl").write_text(lines[0] + lines[1][:40])
    run_benchmark(scenes, "oracle", GraspConfig(), out, progress=False)
    rows2 = read_attempts(out / "attempts.jsonl")
    assert rows2[0] == rows[0]
    assert [(r["outcome"]["scene_id"], r["outcome"]["target_id"]) for r in rows2] == [
        ("grasp_00000", 1), ("grasp_00000", 2), ("grasp_00001", 1)]
    # deterministic: the redone attempt has the same result
    for key in ("success", "reason", "measurement", "grasp_pose"):
        assert rows2[1]["outcome"][key] == rows[1]["outcome"][key]
    # another configuration must not mix into the same file
    with pytest.raises(ValueError, match="another configuration"):
        run_benchmark(scenes, "oracle", dataclasses.replace(GraspConfig(), execution=dataclasses.replace(
            GraspConfig().execution, hold_s=2.0)), out, progress=False)


@pytest.mark.slow
def test_cli_runs_and_resumes(scenes, tmp_path, capsys):
    from grasp.__main__ import main

    out = tmp_path / "cli"
    args = ["benchmark", "--config", str(ROOT / "configs/grasp/default.yaml"), "--method", "oracle",
            "--scenes", str(scenes), "--limit", "1", "--out", str(out), "--no-progress", "--save-trajectories"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "Grasp benchmark: oracle" in printed and "| **all** | 2 |" in printed
    assert len(read_attempts(out / "attempts.jsonl")) == 2
    assert sorted(p.name for p in (out / "trajectories").iterdir()) == ["grasp_00000_1.json", "grasp_00000_2.json"]
    assert main(args) == 0  # resumed: nothing left to do
    assert len(read_attempts(out / "attempts.jsonl")) == 2
    with pytest.raises(SystemExit):
        main(["benchmark", "--method", "oracle", "--scenes", str(scenes), "--out", str(out), "--noisy"])
    assert main(["assets", "--quiet", "--cache-root", str(tmp_path / "robot")]) == 0


def test_a_scene_finds_its_database_by_id_and_a_mismatch_is_named(small_db, tmp_path, monkeypatch):
    import shutil

    from grasp.benchmark import DatabaseResolver

    monkeypatch.setenv("TABLETOP_TWIN_CACHE", str(tmp_path))
    shutil.copytree(small_db.root, tmp_path / "objects" / small_db.id)
    spec = SceneSpec("s", objects=[], object_db=small_db.id)
    assert DatabaseResolver()(spec).id == small_db.id
    # a folder whose index names another database (e.g. renamed by hand) is refused, not used
    shutil.copytree(small_db.root, tmp_path / "objects" / "procedural-seed0")
    with pytest.raises(ValueError, match="names object database 'procedural-seed0'.*holds 'procedural-small'"):
        DatabaseResolver()(SceneSpec("s", objects=[], object_db="procedural-seed0"))
