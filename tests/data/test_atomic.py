"""Temporaries that a killed writer left are removed by the next write and by a resume."""

import os
import subprocess
import sys
import time

from data.atomic import STALE_AFTER_S, _writer, remove_stale_temporaries, write_text_atomic


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_stale_temporaries_are_removed_and_live_ones_kept(tmp_path):
    host = _writer().split("~")[0]
    killed = tmp_path / f".0007_depth.{host}~{dead_pid()}.abc123.tmp.png"
    old_style = tmp_path / ".0007_depth.x1y2z3.tmp.png"  # no writer in the name: stale once old
    live = tmp_path / f".0007_depth.{_writer()}.def456.tmp.png"  # this process: still writing
    other_host = tmp_path / f".0007_depth.elsewhere~{os.getpid()}.ghi789.tmp.png"  # fresh, another host
    for p in (killed, old_style, live, other_host):
        p.write_bytes(b"partial")
    old = time.time() - STALE_AFTER_S - 10
    os.utime(old_style, (old, old))
    write_text_atomic(tmp_path / "0007_depth.png", "whole")
    assert not killed.exists() and not old_style.exists()
    assert live.exists() and other_host.exists()
    assert (tmp_path / "0007_depth.png").read_text() == "whole"


def test_resume_sweep_covers_the_tree(tmp_path):
    host = _writer().split("~")[0]
    nested = tmp_path / "train" / "train_00001"
    nested.mkdir(parents=True)
    killed = nested / f".0003_meta.{host}~{dead_pid()}.q1w2e3.tmp.json"
    killed.write_text("{")
    keep = nested / "0002_meta.json"
    keep.write_text("{}")
    assert remove_stale_temporaries(tmp_path) == [killed]
    assert keep.exists() and not killed.exists()
