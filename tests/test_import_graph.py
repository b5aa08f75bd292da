"""The project's modules import each other without cycles; ``grasp.config`` stays light.

The graph is read from the source (AST), not by importing anything. Nodes are the modules
of the packages :data:`PACKAGES` (a package is its ``__init__``). Every ``import`` and
``from ... import`` statement of a module is an edge to the project module it names,
wherever the statement is: at module level, inside a function (a deferred import still
runs, later), under ``if TYPE_CHECKING:`` (type-only imports count too: a cycle there is
a layering fault even when it cannot fail at run time) or in ``try``. Relative imports
are resolved against the importing module's package.

How a statement maps to an edge:

* ``import a.b.c`` and ``from a.b import c`` where ``a.b.c`` is a module: an edge to
  ``a.b.c`` only. The parent packages ``a`` and ``a.b`` are initialised first, but every
  submodule needs its parents, so counting them would report each package whose
  ``__init__`` re-exports its submodules; a real cycle through an ``__init__`` still shows
  up as ``... -> a.b -> a.b.x -> ...`` because of the ``__init__``'s own imports.
* ``from a.b import X`` where ``X`` is a name: an edge to the package ``a.b``, whose
  ``__init__`` runs all its module-level imports -- except for names that a lazy
  package ``__init__`` (one with a module-level ``__getattr__``, e.g. ``posenet`` and
  ``posenet.metrics``) binds only on demand: such a name (imported by the ``__init__``
  only inside a function or under ``if TYPE_CHECKING:``) counts as imported from the
  module the ``__init__`` takes it from. So ``from posenet import Detection`` inside
  ``posenet.predictor`` is an edge to ``posenet.detection``, which is what runs when the
  name is looked up, and not a cycle through ``posenet/__init__.py``. The ``__init__``
  keeps its own edges (its ``TYPE_CHECKING`` block and ``__getattr__`` imports).
* ``importlib.import_module("...")`` strings are not imports and are not followed.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("data", "posenet", "recon", "grasp", "scripts", "benchmarks")


@dataclass
class Module:
    """One source file: its dotted name, whether it is a package ``__init__``, its tree."""

    name: str
    path: Path
    is_package: bool
    tree: ast.Module
    lazy_exports: dict[str, str] = field(default_factory=dict)
    """Name -> dotted module it is taken from, for names a lazy ``__init__`` binds on demand."""


def _module_name(path: Path) -> tuple[str, bool]:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        return ".".join(parts[:-1]), True
    return ".".join(parts), False


def _resolve_from(module: Module, node: ast.ImportFrom) -> str:
    """The absolute dotted name ``from <here> import ...`` refers to."""
    if node.level == 0:
        return node.module or ""
    package = module.name.split(".") if module.is_package else module.name.split(".")[:-1]
    base = package[: len(package) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _deferred_nodes(tree: ast.Module) -> set[int]:
    """ids of the import statements of ``tree`` that run only on demand: inside a function
    or under ``if TYPE_CHECKING:``."""
    deferred: set[int] = set()

    def mark(body: list[ast.stmt]) -> None:
        for stmt in body:
            for node in ast.walk(stmt):
                if isinstance(node, ast.Import | ast.ImportFrom):
                    deferred.add(id(node))

    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            mark(node.body)
        elif isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            mark(node.body)
    return deferred


def load_modules() -> dict[str, Module]:
    """Every module of :data:`PACKAGES`, parsed; lazy ``__init__`` exports filled in."""
    modules: dict[str, Module] = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            name, is_package = _module_name(path)
            modules[name] = Module(name, path, is_package, ast.parse(path.read_text(), str(path)))
    for module in modules.values():
        tree = module.tree
        is_lazy = any(isinstance(s, ast.FunctionDef) and s.name == "__getattr__" for s in tree.body)
        if not (module.is_package and is_lazy):
            continue
        deferred = _deferred_nodes(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and id(node) in deferred:
                source = _resolve_from(module, node)
                for alias in node.names:
                    module.lazy_exports[alias.asname or alias.name] = source
    return modules


def _known(name: str, modules: dict[str, Module]) -> str | None:
    """``name`` or its longest prefix that is a project module (``a.b.func`` -> ``a.b``)."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


def import_graph(modules: dict[str, Module]) -> dict[str, set[str]]:
    """Module -> the project modules it imports (see the module docstring for the rules)."""
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for module in modules.values():
        targets = graph[module.name]
        for node in ast.walk(module.tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    targets.add(_known(alias.name, modules) or "")
            elif isinstance(node, ast.ImportFrom):
                source = _resolve_from(module, node)
                for alias in node.names:
                    submodule = f"{source}.{alias.name}"
                    if submodule in modules:
                        targets.add(submodule)
                    elif source in modules and alias.name in modules[source].lazy_exports:
                        targets.add(_known(modules[source].lazy_exports[alias.name], modules) or "")
                    else:
                        targets.add(_known(source, modules) or "")
        targets.discard("")
        targets.discard(module.name)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a path ``[a, b, ..., a]``, or None (iterative DFS)."""
    WHITE, GREY, BLACK = 0, 1, 2
    colour = dict.fromkeys(graph, WHITE)
    for start in sorted(graph):
        if colour[start] != WHITE:
            continue
        stack = [(start, iter(sorted(graph[start])))]
        path = [start]
        colour[start] = GREY
        while stack:
            node, children = stack[-1]
            child = next(children, None)
            if child is None:
                stack.pop()
                path.pop()
                colour[node] = BLACK
            elif colour[child] == GREY:
                return path[path.index(child):] + [child]
            elif colour[child] == WHITE:
                colour[child] = GREY
                stack.append((child, iter(sorted(graph[child]))))
                path.append(child)
    return None


def all_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Cycles of ``graph``, found one after another: after each, its closing edge is
    dropped and the search goes on, so every group of modules in a cycle shows up."""
    graph = {k: set(v) for k, v in graph.items()}
    cycles = []
    while (cycle := find_cycle(graph)) is not None:
        cycles.append(cycle)
        graph[cycle[-2]].discard(cycle[-1])
    return cycles


# ============================================================================ the tests


def test_scan_sees_the_project():
    """The scan finds the packages and resolves the import forms it claims to."""
    modules = load_modules()
    graph = import_graph(modules)
    assert {"grasp.benchmark", "grasp.config", "posenet", "data.sim", "benchmarks.harness"} <= set(modules)
    assert "grasp.config" in graph["grasp.benchmark"]  # a module-level import
    assert "grasp.config" in graph["grasp.transfer"]
    assert "benchmarks.harness" in graph["benchmarks.bench_grasp"]
    assert "scripts.demo_report" in graph["scripts.demo"]  # a function-local import
    assert modules["posenet"].lazy_exports["Detection"] == "posenet.detection"
    assert "posenet.detection" in graph["posenet"]  # the lazy __init__'s TYPE_CHECKING imports


def test_lazy_package_names_count_as_imports_of_their_module():
    """``from posenet import Detection`` leads to ``posenet.detection`` (bound on demand by
    the lazy ``__init__``); a name a package binds at import time leads to the package."""
    modules = load_modules()
    code = ("from posenet import Detection\nfrom posenet.metrics import PoseMAP, iou_3d\n"
            "from . import version\nfrom .network import FFB6D\n")
    modules["posenet.probe"] = Module("posenet.probe", ROOT / "posenet/probe.py", False, ast.parse(code))
    assert import_graph(modules)["posenet.probe"] == {
        "posenet.detection", "posenet.metrics.pose_map", "posenet.metrics", "posenet.version", "posenet.network"}


def test_find_cycle_reports_the_path():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert find_cycle(graph) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycles():
    """No module of the project imports itself back, not even through type-only or
    function-local imports."""
    cycles = all_cycles(import_graph(load_modules()))
    assert not cycles, "import cycles:\n" + "\n".join("  " + " -> ".join(c) for c in cycles)


# What each package may import of the others (README, "Packages import one way").
LAYERS = {"data": set(), "posenet": {"data"}, "recon": {"data", "posenet"}, "grasp": {"data"}}


def test_packages_import_one_way_as_the_readme_says():
    """``data`` imports no other package, ``posenet`` only ``data``, ``recon`` ``data`` and
    ``posenet``, ``grasp`` only ``data``: a twin reaches grasping as a SceneSpec file."""
    graph = import_graph(load_modules())
    wrong = sorted(f"{src} -> {dst}" for src, dsts in graph.items() for dst in dsts
                   if (a := src.split(".")[0]) in LAYERS and (b := dst.split(".")[0]) in LAYERS
                   and a != b and b not in LAYERS[a])
    assert not wrong, "imports against the layering:\n  " + "\n  ".join(wrong)


def test_grasp_config_does_not_load_the_simulator():
    """``import grasp.config`` (what ``python -m grasp`` needs for its options) loads none
    of SAPIEN, MPlib, Open3D or torch."""
    heavy = ("sapien", "mplib", "open3d", "torch")
    code = ("import sys, grasp.config; "
            f"print(' '.join(m for m in {heavy!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"import grasp.config loaded: {out.stdout.strip()}"
