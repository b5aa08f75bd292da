"""The README's Python API and commands work as written.

* its ```python blocks run (on a random-weight tiny bundle as ``model.pt`` and a synthetic
  RGB-D frame as ``rgb, depth, K``);
* every dotted name of the project it shows (``posenet.Predictor.from_checkpoint``,
  ``data.objects.shapenet.import_shapenet``, ...) and the short names of its text
  (``FFB6DConfig.full()``, ``iou_3d(..., mode=...)``, ...) resolve by import, the way the
  README spells them; ``iou_3d`` gets a real call;
* every ``python -m`` line parses with its module's own argument parser (nothing runs).
"""

from __future__ import annotations

import importlib
import json
import re
import shlex
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
PROJECT_PACKAGES = ("data", "posenet", "recon", "grasp")

SHORT_NAMES = {
    # as the README writes it -> where it lives
    "FFB6DConfig.full()": "posenet.FFB6DConfig.full",
    ".tiny()": "posenet.FFB6DConfig.tiny",
    'iou_3d(..., mode="exact" | "nocs" | "aabb")': "posenet.metrics.iou_3d",
    "PoseMAP": "posenet.metrics.PoseMAP",
    "Detection": "posenet.Detection",
    "PoseDataModule": "data.datamodule.PoseDataModule",
    "SceneSpec": "data.scene_spec.SceneSpec",
}
"""Names the README shows without their package; each must appear there in backticks."""


def fenced_blocks(text: str, language: str) -> list[tuple[int, str]]:
    """``(line number, dedented code)`` of every ```<language> block (also indented ones)."""
    blocks, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        m = re.match(r"^(\s*)```(\w*)\s*$", lines[i])
        if not m:
            i += 1
            continue
        start, lang, body = i + 1, m[2], []
        i += 1
        while i < len(lines) and not re.match(r"^\s*```\s*$", lines[i]):
            body.append(lines[i])
            i += 1
        i += 1
        if lang == language:
            blocks.append((start, textwrap.dedent("\n".join(body))))
    return blocks


def resolve(dotted: str):
    """The object ``dotted`` names: the longest importable module prefix, then attributes."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        name = ".".join(parts[:i])
        try:
            obj = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name is not None and name.startswith(err.name) and err.name.split(".")[0] in PROJECT_PACKAGES:
                continue  # not a module: an attribute of the shorter prefix
            raise
        for attr in parts[i:]:
            obj = getattr(obj, attr)  # AttributeError names what is missing
        return obj
    raise ImportError(dotted)


def dotted_project_names(text: str) -> list[str]:
    """Dotted names that start with a project package, e.g. ``posenet.Predictor.from_checkpoint``."""
    packages = "|".join(PROJECT_PACKAGES)
    pattern = rf"(?<![\w./-])((?:{packages})(?:\.[A-Za-z_]\w*)+)"
    return sorted({m for m in re.findall(pattern, text) if not m.endswith((".py", ".yaml", ".json", ".md"))})


@pytest.fixture
def readme_inputs(tmp_path, monkeypatch):
    """``model.pt`` (a tiny FFB6D-8OBB bundle with random weights) in the working folder and
    a 64x48 RGB-D frame of a table with a box on it."""
    import torch

    from data.sampling import InputConfig
    from posenet.export import make_bundle, save_bundle
    from posenet.network import FFB6D, FFB6DConfig
    from posenet.voting import VotingConfig

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    torch.manual_seed(0)
    cfg = FFB6DConfig.tiny(image_width=64, image_height=48, n_points=1024)
    names = ["BG", "bottle", "bowl", "camera", "can", "laptop", "mug"]
    bundle = make_bundle(cfg, FFB6D(cfg).state_dict(), InputConfig(image_size=(64, 48), n_points=1024),
                         VotingConfig(), names)
    save_bundle(bundle, tmp_path / "model.pt")
    monkeypatch.chdir(tmp_path)
    depth = np.full((48, 64), 0.8, np.float32)
    depth[15:30, 20:40] = 0.7
    rgb = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    K = np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]])
    yield {"rgb": rgb, "depth": depth, "K": K}
    torch.set_num_threads(threads)


def test_python_blocks_run(readme_inputs):
    import posenet

    blocks = fenced_blocks(README, "python")
    assert blocks, "the README shows no ```python block"
    assert any("posenet.Predictor" in code for _, code in blocks)
    for line, code in blocks:
        ns = dict(readme_inputs)
        exec(compile(code, f"README.md (block at line {line})", "exec"), ns)
        if "detections" in ns:
            assert isinstance(ns["detections"], list)
            assert all(isinstance(d, posenet.Detection) for d in ns["detections"])


def test_dotted_project_names_resolve():
    names = dotted_project_names(README)
    # What the README shows today; more may come, none of these may go unnoticed.
    assert {"posenet.Predictor", "posenet.Predictor.from_checkpoint", "data.objects.shapenet.import_shapenet",
            "data.datamodule.PoseDataModule"} <= set(names), names
    failed = {}
    for name in names:
        try:
            resolve(name)
        except (ImportError, AttributeError) as err:
            failed[name] = repr(err)
    assert not failed, failed
    import posenet

    assert posenet.Predictor is importlib.import_module("posenet.predictor").Predictor
    assert callable(posenet.Predictor.from_checkpoint) and callable(posenet.Predictor.predict)


def test_short_names_resolve_and_iou_3d_runs():
    for shown, where in SHORT_NAMES.items():
        assert f"`{shown}`" in README, f"the README no longer shows `{shown}`: update SHORT_NAMES"
        assert resolve(where) is not None
    from posenet import FFB6DConfig, Predictor  # noqa: F401  (the README's `from posenet import ...` form)
    from posenet.metrics import iou_3d

    assert FFB6DConfig.full() != FFB6DConfig.tiny()
    cube = np.ones(3) / np.sqrt(3.0)  # unit-norm aspect ratio; metric extents = s * scales = 1 m
    a = np.diag([np.sqrt(3.0)] * 3 + [1.0])
    a[2, 3] = 2.0  # in front of the camera
    b = a.copy()
    b[0, 3] = 0.5  # shifted by half its width: IoU 0.5 / 1.5
    for mode in ("exact", "aabb"):
        assert iou_3d(a, cube, a, cube, mode=mode) == pytest.approx(1.0)
        assert iou_3d(a, cube, b, cube, mode=mode) == pytest.approx(1 / 3)
    assert 0.0 <= iou_3d(a, cube, b, cube, mode="nocs") <= 1.0  # NOCS's axis bug: not 1/3


def test_import_posenet_stays_light():
    code = ("import sys, posenet; assert 'torch' not in sys.modules, 'import posenet loaded torch'; "
            "print(sorted(posenet.__all__))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    import posenet

    for name in posenet.__all__:
        assert getattr(posenet, name) is not None
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        posenet.Nope  # noqa: B018


def readme_commands() -> list[tuple[str, list[str]]]:
    """``(module, argv)`` of every ``python -m`` command the README shows: the lines of its
    ```bash blocks and its inline code spans. A span that only names a command
    (``python -m posenet evaluate``) is checked as ``... --help``."""
    commands = []
    for _, code in fenced_blocks(README, "bash"):
        for line in code.splitlines():
            m = re.match(r"^\s*python -m ([\w.]+)(.*)$", line)
            if m:
                commands.append((m[1], shlex.split(m[2], comments=True)))
    prose = re.sub(r"^\s*```\w*\s*$.*?^\s*```\s*$", "", README, flags=re.S | re.M)
    for m in re.finditer(r"`python -m ([\w.]+)([^`]*)`", prose):
        argv = shlex.split(m[2])
        if len(argv) <= 1 and not any(a.startswith("-") for a in argv):
            argv = [*argv, "--help"]
        commands.append((m[1], argv))
    return commands


PARSE_ONLY = r"""
import argparse, json, runpy, sys
class Parsed(Exception):
    pass
_parse = argparse.ArgumentParser.parse_args
def parse_args(self, args=None, namespace=None):
    _parse(self, args, namespace)  # errors exit 2 with argparse's message
    raise Parsed()
argparse.ArgumentParser.parse_args = parse_args
results = []
for module, argv in json.loads(sys.argv[1]):
    sys.argv = [module, *argv]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
        results.append("ran without parsing its arguments")
    except Parsed:
        results.append("ok")
    except SystemExit as e:
        results.append(f"exit {e.code}")
    except Exception as e:
        results.append(repr(e))
print(json.dumps(results))
"""


def test_python_m_lines_parse():
    from posenet.__main__ import LIGHTNING_SUBCOMMANDS, SUBCOMMANDS

    commands = readme_commands()
    modules = {m for m, _ in commands}
    assert {"data", "posenet", "recon", "grasp", "benchmarks.run_all"} <= modules, modules
    plain = []
    for module, argv in commands:
        if module == "posenet" and argv and argv[0] in LIGHTNING_SUBCOMMANDS:
            # LightningCLI would start the run; check the command and its config file.
            config = argv[argv.index("--config") + 1]
            assert (ROOT / config).is_file(), f"python -m posenet {' '.join(argv)}: no {config}"
            continue
        if module == "posenet":
            assert argv[0] in SUBCOMMANDS, argv
        plain.append((module, argv))
    proc = subprocess.run([sys.executable, "-c", PARSE_ONLY, json.dumps(plain)], capture_output=True, text=True,
                          timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads(proc.stdout.strip().splitlines()[-1])
    expected = ["exit 0" if a[-1:] == ["--help"] else "ok" for _, a in plain]
    bad = {f"python -m {m} {' '.join(a)}": r for (m, a), r, e in zip(plain, results, expected, strict=True) if r != e}
    assert not bad, (bad, proc.stderr[-3000:])
