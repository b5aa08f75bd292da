"""Checks shared by the tests of YAML config files (recon, grasp): a loaded dataclass holds
exactly what its file sets, and the defaults where the file is silent.

Imported as a plain module: pytest puts ``tests/`` on ``sys.path`` for its ``conftest.py``.
"""

from __future__ import annotations

import dataclasses


def plain(value):
    """Tuples (nested too) as lists, for comparing loaded values with YAML ones."""
    return [plain(v) for v in value] if isinstance(value, list | tuple) else value


def set_leaves(raw: dict, prefix: str = "") -> dict:
    """``{"a.b.c": value}`` of every value a YAML mapping sets."""
    out = {}
    for key, value in raw.items():
        if isinstance(value, dict):
            out.update(set_leaves(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def assert_carries(obj, raw: dict, default, where: str) -> int:
    """Every value ``raw`` (a YAML section) sets is in the dataclass ``obj``, and every field
    the section leaves out has ``default``'s value. Returns how many values ``raw`` set."""
    assert dataclasses.is_dataclass(obj), where
    assert set(raw) <= {f.name for f in dataclasses.fields(obj)}, where
    n = 0
    for f in dataclasses.fields(obj):
        got, path = getattr(obj, f.name), f"{where}.{f.name}"
        if f.name not in raw:
            assert got == getattr(default, f.name), path
        elif isinstance(raw[f.name], dict) and dataclasses.is_dataclass(got):
            n += assert_carries(got, raw[f.name], getattr(default, f.name), path)
        else:
            assert plain(got) == raw[f.name], (path, got, raw[f.name])
            n += 1
    return n
