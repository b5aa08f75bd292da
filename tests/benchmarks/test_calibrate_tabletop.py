"""benchmarks.calibrate_tabletop: bad input is refused with a message naming it."""

from __future__ import annotations

from pathlib import Path

from benchmarks.calibrate_tabletop import main


def test_a_bad_frame_stride_or_a_missing_bundle_is_an_error(tmp_path: Path, capsys):
    assert main(["--every", "0", "--out", str(tmp_path / "c.md")]) == 2
    assert "--every" in capsys.readouterr().err
    missing = tmp_path / "none.pt"
    assert main(["--bundle", str(missing), "--out", str(tmp_path / "c.md")]) == 2
    assert str(missing) in capsys.readouterr().err
    assert not (tmp_path / "c.md").exists()
