"""The benchmark harness (thread pinning, sections with their JSON) and run_all's registry."""

from __future__ import annotations

import importlib.util
import json
import os

from benchmarks import harness, run_all

SECTION = """## A benchmark

Machine: somewhere.

| method | attempts | success |
|---|---:|---:|
| ours | 203 | **72.9%** |
| thesis | - | 46.36 % |

Failure reasons:

| reason | attempts |
|---|---:|
| slipped | 24 |
"""


def test_markdown_tables_become_rows_with_numbers():
    tables = harness.markdown_tables(SECTION)
    assert [t["columns"] for t in tables] == [["method", "attempts", "success"], ["reason", "attempts"]]
    assert tables[0]["rows"][0] == {"method": "ours", "attempts": 203, "success": 72.9}
    assert tables[0]["rows"][1] == {"method": "thesis", "attempts": "-", "success": 46.36}
    assert tables[1]["after"] == "Failure reasons:"
    assert tables[1]["rows"] == [{"reason": "slipped", "attempts": 24}]


def test_write_section_writes_the_markdown_and_its_figures(tmp_path):
    path = harness.write_section(tmp_path / "results" / "demo.md", SECTION)
    assert path.read_text() == SECTION
    js = json.loads(path.with_suffix(".json").read_text())
    assert js["section"] == "demo" and len(js["tables"]) == 2
    harness.write_section(path, SECTION, {"success_rate": 72.9})
    assert json.loads(path.with_suffix(".json").read_text()) == {"success_rate": 72.9}
    assert sorted(p.name for p in path.parent.iterdir()) == ["demo.json", "demo.md"]  # no temporaries left


def test_pin_threads_keeps_the_callers_choice_unless_forced(monkeypatch):
    for var in harness.THREAD_VARS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    harness.pin_threads()
    assert os.environ["OMP_NUM_THREADS"] == "3" and os.environ["MKL_NUM_THREADS"] == "1"
    harness.pin_threads(2, force=True)
    assert all(os.environ[v] == "2" for v in harness.THREAD_VARS)


def test_machine_line_names_only_imported_packages():
    line = harness.machine("json", "surely_not_a_module_name")
    assert "logical cores" in line and "Python" in line and "surely_not" not in line


def test_registry_sections_are_unique_and_their_scripts_exist():
    names = [s.name for s in run_all.SECTIONS]
    assert len(names) == len(set(names))
    for s in run_all.SECTIONS:
        assert importlib.util.find_spec(s.module) is not None, s


def test_every_committed_section_is_regenerated_by_the_registry():
    """A section in benchmarks/results without a registry entry could never be rerun by
    ``run_all`` and would go stale silently."""
    committed = {p.stem for p in run_all.RESULTS.glob("*.md")}
    assert committed <= set(run_all.ORDER), sorted(committed - set(run_all.ORDER))


def test_assemble_orders_the_sections_and_writes_nothing_but_the_file(tmp_path, monkeypatch, capsys):
    results = tmp_path / "results"
    results.mkdir()
    first, unknown = run_all.ORDER[0], "zz_extra"
    harness.write_section(results / f"{first}.md", SECTION)
    (results / f"{unknown}.md").write_text("## An extra section\n\nNo JSON beside it.\n")
    monkeypatch.setattr(run_all, "RESULTS", results)
    monkeypatch.setattr(run_all, "OUT", tmp_path / "BENCHMARKS.md")
    out = run_all.assemble()
    text = out.read_text()
    assert text.index("## A benchmark") < text.index("## An extra section")  # registry order, then the rest
    assert sorted(p.name for p in results.iterdir()) == [f"{first}.json", f"{first}.md", f"{unknown}.md"]
    assert unknown in capsys.readouterr().err
