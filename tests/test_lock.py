"""requirements.lock: what scripts/setup.sh installs, pinned.

The lock must pin (``==``) every distribution pyproject.toml names (dependencies and dev
extras) at a version inside pyproject's range, and the whole set they pull in; setup.sh
must install through it and re-install when it changes. ``scripts/lock.sh`` (``make lock``)
rewrites it; ``scripts/lock.sh --check`` (CI) compares it with the venv.
"""

from __future__ import annotations

import importlib.metadata as md
import re
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([A-Za-z0-9.!_-]+)$")


def locked() -> dict[str, Version]:
    pins: dict[str, Version] = {}
    for n, line in enumerate((ROOT / "requirements.lock").read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        m = PIN.match(line)
        assert m, f"requirements.lock:{n}: not a plain name==version pin: {line!r}"
        name = canonicalize_name(m[1])
        assert name not in pins, f"requirements.lock:{n}: {name} pinned twice"
        pins[name] = Version(m[2])
    return pins


def project_requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        reqs += extra
    return [Requirement(r) for r in reqs]


def test_every_pyproject_dependency_is_pinned_inside_its_range():
    pins = locked()
    assert len(pins) > 50  # the whole environment, not only the direct dependencies
    assert canonicalize_name("tabletop-twin") not in pins  # the project is installed editable
    reqs = project_requirements()
    assert {canonicalize_name(r.name) for r in reqs} >= {"torch", "trimesh", "scipy", "manifold3d", "coacd", "numba"}
    for r in reqs:
        name = canonicalize_name(r.name)
        assert name in pins, f"pyproject.toml names {r.name}, requirements.lock does not pin it (run make lock)"
        assert r.specifier.contains(pins[name], prereleases=True), (
            f"requirements.lock pins {name}=={pins[name]}, outside pyproject.toml's {r.name}{r.specifier}"
        )
    assert str(pins["torch"]) == "2.13.0"  # no local label: a CUDA build of 2.13.0 satisfies it too


def test_the_lock_is_closed_under_the_installed_requirements():
    """Whatever the pinned packages require (for this platform, with the extras asked for) is
    pinned too, so pip resolves nothing outside the lock."""
    pins = locked()
    todo = [(canonicalize_name(r.name), frozenset(r.extras)) for r in project_requirements()]
    seen: set[tuple[str, frozenset]] = set()
    missing = []
    while todo:
        name, extras = todo.pop()
        if (name, extras) in seen:
            continue
        seen.add((name, extras))
        try:
            requires = md.requires(name) or []
        except md.PackageNotFoundError:
            missing.append(f"{name} (locked but not installed: is this the venv scripts/setup.sh built?)")
            continue
        for text in requires:
            r = Requirement(text)
            envs = [{"extra": e} for e in extras] or [{"extra": ""}]
            if r.marker is not None and not any(r.marker.evaluate(env) for env in envs):
                continue
            dep = canonicalize_name(r.name)
            if dep not in pins:
                missing.append(f"{dep} (required by {name}: {text})")
            else:
                todo.append((dep, frozenset(r.extras)))
    assert not missing, "not in requirements.lock (run make lock): " + "; ".join(sorted(set(missing)))


def test_setup_installs_through_the_lock_and_reinstalls_when_it_changes():
    setup = (ROOT / "scripts" / "setup.sh").read_text()
    installs = [line for line in setup.splitlines() if "pip install" in line and not line.lstrip().startswith("#")]
    assert len(installs) >= 3, installs
    for line in installs:
        assert '-c "$lock"' in line, f"setup.sh installs outside the lock: {line.strip()}"
    assert 'local lock="$ROOT/requirements.lock"' in setup
    stamp = [line for line in setup.splitlines() if line.strip().startswith("want=")]
    assert stamp and all('"$lock"' in line and "pyproject.toml" in line for line in stamp), stamp
    ci = (ROOT / ".ci" / "run").read_text()
    assert "scripts/lock.sh --check" in ci and "make test" in ci
