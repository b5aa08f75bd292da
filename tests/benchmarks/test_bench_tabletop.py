"""benchmarks.bench_tabletop: its frame files are the ones bench_views reads."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from benchmarks.bench_tabletop import MARKER, claim_folder, frame_file, weights_digest
from benchmarks.bench_views import view_of


def test_frame_files_name_scene_and_view_as_bench_views_reads_them(tmp_path: Path):
    path = frame_file(tmp_path, "test_00007/0120")
    assert path == tmp_path / "test_00007__0120.json"
    assert view_of(path) == 120


def test_a_results_folder_resumes_only_for_the_same_weights_and_prior(tmp_path: Path):
    """The folder of one bundle's results is not topped up by another's (an older network
    left in outputs/ would otherwise stand for a new one)."""
    a = {"w": torch.zeros(3), "b": torch.ones(2)}
    b = {"w": torch.zeros(3), "b": torch.tensor([1.0, 2.0])}
    assert weights_digest(a) == weights_digest(dict(reversed(list(a.items())))) != weights_digest(b)
    out = tmp_path / "on"
    claim_folder(out, "A")
    (out / "test_00000__0000.json").write_text("{}")
    claim_folder(out, "A")  # resume
    with pytest.raises(SystemExit, match="other weights"):
        claim_folder(out, "B")
    (out / MARKER).unlink()
    with pytest.raises(SystemExit, match="unknown weights"):
        claim_folder(out, "A")
