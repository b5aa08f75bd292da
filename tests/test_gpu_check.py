"""benchmarks/gpu_check.py --dry-run (scripts/gpu_check.sh runs it): every figure of the GPU
readiness check, on the CPU at a tiny size, labelled as not being GPU figures."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest

from benchmarks.gpu_check import DRY_RUN_NOTE, FIGURES, RESULTS

REPO = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.render, pytest.mark.slow]


@pytest.fixture(scope="module")
def dry_run(tmp_path_factory):
    """The dry run, in this process (its figures are the script's, whatever runs them)."""
    from benchmarks.gpu_check import main

    out = tmp_path_factory.mktemp("gpu_check")
    return main(["--dry-run", "--out", str(out)]), out


def test_the_dry_run_gives_every_figure(dry_run):
    rc, out = dry_run
    assert rc == 0, (out / "gpu_check.json").read_text()
    report = json.loads((out / "gpu_check.json").read_text())
    assert set(FIGURES) <= set(report["figures"])
    for name in FIGURES:
        value = report["figures"][name]
        assert isinstance(value, float | int) and math.isfinite(value) and value > 0, (name, value)
    assert report["complete"] is True and report["errors"] == {}
    assert report["settings"]["training"]["network"] == "FFB6DConfig.tiny()"
    assert report["details"]["voting_instances"] > 0  # voting found the synthetic boxes
    assert 0 < report["details"]["simkinect_valid_fraction"] <= 1
    assert report["details"]["render_object_pixels_per_frame"] > 0  # the rendered views show the objects


def test_the_dry_run_says_it_is_no_gpu_figure(dry_run):
    _, out = dry_run
    report = json.loads((out / "gpu_check.json").read_text())
    assert report["dry_run"] is True and report["gpu_figures"] is False
    assert report["note"] == DRY_RUN_NOTE and "NOT GPU figures" in report["note"]
    assert report["device"]["type"] == "cpu" and report["device"]["name"].startswith("CPU")
    md = (out / "gpu_check.md").read_text()
    assert md.startswith("## GPU readiness") and "NOT GPU figures" in md
    assert "| training, bf16-mixed |" in md and "n/a" not in md


def test_the_script_runs_the_module():
    res = subprocess.run([str(REPO / "scripts" / "gpu_check.sh"), "--help"], cwd=REPO, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr
    assert "--dry-run" in res.stdout and "GPU readiness" in res.stdout


def test_dry_run_figures_never_go_into_the_gpu_results():
    from benchmarks.gpu_check import main

    before = sorted(RESULTS.glob("*")) if RESULTS.exists() else []
    assert main(["--dry-run", "--out", str(RESULTS)]) == 2
    assert (sorted(RESULTS.glob("*")) if RESULTS.exists() else []) == before
