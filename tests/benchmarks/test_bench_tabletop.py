"""benchmarks.bench_tabletop: its frame files are the ones bench_views reads."""

from __future__ import annotations

from pathlib import Path

from benchmarks.bench_tabletop import frame_file
from benchmarks.bench_views import view_of


def test_frame_files_name_scene_and_view_as_bench_views_reads_them(tmp_path: Path):
    path = frame_file(tmp_path, "test_00007/0120")
    assert path == tmp_path / "test_00007__0120.json"
    assert view_of(path) == 120
