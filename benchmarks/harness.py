"""What every benchmark script shares: thread pinning, the machine line, the load watch, and
writing a section with its figures.

A script starts with ``from benchmarks.harness import pin_threads; pin_threads()`` before it
imports numpy or torch (the BLAS and OpenMP pools read their size once, at import). This
module imports neither, so that call is cheap and comes first.

Each script writes ``benchmarks/results/<name>.md`` (its section of BENCHMARKS.md) and
``benchmarks/results/<name>.json`` (its figures) through :func:`write_section`; where a script
gives no figures of its own, the JSON holds the section's Markdown tables as rows.
"""

from __future__ import annotations

import json
import os
import platform
import re
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def pin_threads(n: int = 1, force: bool = False) -> None:
    """Size the OpenMP / BLAS pools to ``n`` threads (unless the caller's environment already
    sets them and ``force`` is false). Call before numpy or torch is imported."""
    for var in THREAD_VARS:
        if force:
            os.environ[var] = str(n)
        else:
            os.environ.setdefault(var, str(n))


def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (else what ``platform`` knows)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def versions(*names: str) -> str:
    """``"numpy 1.26.4, torch 2.13.0+cpu"`` for the named packages this process has imported
    (a name not imported is left out: this never imports anything)."""
    out = []
    for name in names:
        mod = sys.modules.get(name)
        version = getattr(mod, "__version__", None) if mod is not None else None
        if version is not None:
            out.append(f"{name} {version}")
    return ", ".join(out)


def machine(*packages: str, note: str = "") -> str:
    """One line on the machine: CPU model, logical cores, Python and the named packages'
    versions (see :func:`versions`), then ``note`` (e.g. "numpy pinned to one thread")."""
    parts = [f"{cpu_model()}, {os.cpu_count()} logical cores", f"Python {platform.python_version()}"]
    pkgs = versions(*packages)
    if pkgs:
        parts.append(pkgs)
    text = "; ".join(parts)
    return f"{text}; {note}" if note else text


class LoadWatch:
    """The 1-minute load average before and after a block (``with LoadWatch() as load:``):
    above about the core count, other jobs shared the CPU and wall times are inflated."""

    def __init__(self) -> None:
        self.before = self.after = os.getloadavg()[0]

    def __enter__(self) -> LoadWatch:
        self.before = os.getloadavg()[0]
        return self

    def __exit__(self, *exc: object) -> None:
        self.after = os.getloadavg()[0]

    def as_dict(self) -> dict[str, float]:
        return {"before": round(self.before, 2), "after": round(self.after, 2)}

    def __str__(self) -> str:
        return f"load average {self.before:.2f} / {self.after:.2f} before / after"


_CELL_NUMBER = re.compile(r"^\*{0,2}(-?\d+(?:\.\d+)?)\s*(%?)\*{0,2}$")


def _cell(text: str) -> Any:
    """A table cell as a number where it is one (``**72.9%**`` -> 72.9), else the text."""
    text = text.strip()
    m = _CELL_NUMBER.match(text)
    if m:
        value = float(m.group(1))
        return int(value) if value.is_integer() and "." not in m.group(1) else value
    return text


def markdown_tables(text: str) -> list[dict[str, Any]]:
    """Every pipe table of a Markdown text as ``{"after": <the last heading or line before
    it>, "columns": [...], "rows": [{column: cell}, ...]}``; numeric cells become numbers."""
    tables: list[dict[str, Any]] = []
    lines = text.splitlines()
    i, context = 0, ""
    while i < len(lines):
        line = lines[i].strip()
        sep = lines[i + 1].strip() if i + 1 < len(lines) else ""
        if line.startswith("|") and re.fullmatch(r"\|(\s*:?-{3,}:?\s*\|)+", sep):
            columns = [c.strip() for c in line.strip("|").split("|")]
            rows, i = [], i + 2
            while i < len(lines) and lines[i].strip().startswith("|"):
                cells = [c for c in lines[i].strip().strip("|").split("|")]
                rows.append({col: _cell(c) for col, c in zip(columns, cells, strict=False)})
                i += 1
            tables.append({"after": context, "columns": columns, "rows": rows})
            continue
        if line:
            context = line.lstrip("#").strip()
        i += 1
    return tables


def write_section(path: str | os.PathLike[str], text: str, figures: dict[str, Any] | None = None) -> Path:
    """Write a section (Markdown) to ``path`` and its figures to the same name with ``.json``,
    both atomically; without ``figures``, the JSON holds the section's tables
    (:func:`markdown_tables`). Returns the Markdown path."""
    from data.atomic import write_text_atomic

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    body = text.rstrip() + "\n"
    payload = figures if figures is not None else {"section": path.stem, "tables": markdown_tables(body)}
    write_text_atomic(path.with_suffix(".json"), json.dumps(payload, indent=1, default=str) + "\n")
    write_text_atomic(path, body)
    return path


def load_predictor_and_frames(bundle: Path, frames: Path) -> tuple[Any, Any] | None:
    """``(Predictor, FrameDataset)`` of an exported ``bundle`` and a folder of ``frames`` (NOCS
    layout and sidecars, no NOCS maps loaded), or None after printing to stderr why not (no
    bundle there, or a folder that is not a frame set): a benchmark then exits with 2."""
    from data.datasets import FrameDataset
    from posenet.predictor import Predictor

    if not Path(bundle).is_file():
        print(f"error: no bundle at {bundle}", file=sys.stderr)
        return None
    try:
        dataset = FrameDataset(frames, load_coord=False)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return None
    return Predictor.from_checkpoint(bundle), dataset
