"""The generation CLI: resumable, deterministic, safe to kill."""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from data.config import DatasetConfig
from data.datasets import FrameDataset
from data.generate import generate, parse_shard

pytestmark = [pytest.mark.render, pytest.mark.slow]


def small_config(tmp_path, db_root, n_views=4):
    cfg = {
        "seed": 3,
        "objects": {"root": str(db_root)},
        "sampler": {"min_objects": 5, "max_objects": 6},
        "sets": {"train": {"count": 2, "models": "train", "views": [0, 40, 300, 900][:n_views]},
                 "grasp": {"count": 1, "models": "all", "views": "none"}},
        "render": {"width": 160, "height": 120},
    }
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, small_db):
    """The small config generated once, in this process, without interruption:
    ``(config path, output folder, summary)``; the reference the other runs must reproduce
    byte for byte. Tests read it and never write into it."""
    tmp = tmp_path_factory.mktemp("generate")
    cfg_path = small_config(tmp, small_db.root)
    out = tmp / "full"
    return cfg_path, out, generate(DatasetConfig.from_yaml(cfg_path), out, progress=False)


def test_generate_layout_and_loader(uninterrupted, tmp_path):
    cfg_path, full, s = uninterrupted
    assert s.frames_rendered == 8 and s.scenes_sampled == 3
    assert (full / "grasp" / "grasp_00000" / "scene.json").exists()
    assert not list((full / "grasp" / "grasp_00000").glob("*.png"))
    ds = FrameDataset(full / "train")
    assert len(ds) == 8
    f = ds[0]
    assert f.depth_noisy is not None and f.depth.shape == (120, 160)
    out = tmp_path / "ds"
    shutil.copytree(full, out)
    again = generate(DatasetConfig.from_yaml(cfg_path), out, progress=False)  # nothing left to do
    assert again.frames_rendered == 0 and again.frames_skipped == 8 and again.scenes_reused == 3


def test_killed_and_resumed_equals_uninterrupted(uninterrupted, tmp_path):
    cfg_path, full, _ = uninterrupted
    resumed = tmp_path / "resumed"
    cmd = [sys.executable, "-m", "data", "generate", "--config", str(cfg_path), "--no-progress"]
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    proc = subprocess.Popen(cmd + ["--out", str(resumed)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(resumed.rglob("*_meta.json"))) < 3:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    n_before = len(list(resumed.rglob("*_meta.json")))
    assert 0 < n_before < 8, "the kill should land mid-run"
    subprocess.run(cmd + ["--out", str(resumed)], check=True, env=env, capture_output=True)
    leftovers = [p for p in resumed.rglob(".*") if p.is_file()]
    assert not leftovers
    # The command line, killed and resumed, writes the same bytes as the uninterrupted run.
    assert digest(resumed) == digest(full)
    # Two worker processes produce the same bytes as one.
    parallel = tmp_path / "parallel"
    subprocess.run(cmd + ["--out", str(parallel), "--workers", "2"], check=True, env=env, capture_output=True)
    assert digest(parallel) == digest(full)


def test_scenes_only_renders_nothing(tmp_path, small_db):
    cfg = DatasetConfig.from_yaml(small_config(tmp_path, small_db.root))
    s = generate(cfg, tmp_path / "specs", progress=False, render=False)
    assert s.scenes_sampled == 3 and s.frames_rendered == 0
    assert not list((tmp_path / "specs").rglob("*.png"))


def test_config_errors_name_the_culprit(tmp_path, small_db):
    bad = tmp_path / "bad.yaml"
    bad.write_text("seed: 0\nrender: {widht: 3}\n")
    with pytest.raises(ValueError, match=r"bad.yaml:render: unknown key\(s\) \['widht'\]"):
        DatasetConfig.from_yaml(bad)
    with pytest.raises(ValueError, match="--shard"):
        parse_shard("3")
    cfg = DatasetConfig.from_yaml(small_config(tmp_path, small_db.root))
    out = tmp_path / "ds"
    generate(cfg, out, progress=False, sets=["grasp"])
    other = DatasetConfig.from_yaml(small_config(tmp_path, small_db.root, n_views=2))
    with pytest.raises(ValueError, match="different config"):
        generate(other, out, progress=False)
    assert json.loads((out / "dataset.json").read_text())["config"]["seed"] == 3
